// Stand-in for Gloo's header of this name (see ../../README.md): c10d holds transport
// devices and buffers through shared_ptr and unique_ptr only, so their layout never
// matters here; the destructors are declared (not defined) so that deleting one goes
// through the real object's vtable and this file emits no vtable of its own.
#pragma once

namespace gloo {
namespace transport {
class Device {
 public:
  virtual ~Device();
};
class UnboundBuffer {
 public:
  virtual ~UnboundBuffer();
};
}  // namespace transport
}  // namespace gloo
