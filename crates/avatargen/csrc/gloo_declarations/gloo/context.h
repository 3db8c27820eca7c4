// Stand-in for Gloo's header of this name (see ../README.md). c10d holds Gloo contexts
// through shared_ptr only; the one member its inline code calls is setTimeout.
#pragma once
#include <chrono>

namespace gloo {
class Context {
 public:
  void setTimeout(std::chrono::milliseconds timeout);
};
}  // namespace gloo
