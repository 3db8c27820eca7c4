// Stand-in for Gloo's header of this name (see ../../README.md): the abstract store
// that c10d's GlooStore overrides, with the virtual functions in Gloo's own order so the
// vtable c10d's GlooStore was compiled against is the one this declares. Gloo's newer
// "store v2" members stay out, as GLOO_STORE_HAS_STORE_V2 is left undefined.
#pragma once
#include <chrono>
#include <string>
#include <vector>

namespace gloo {
namespace rendezvous {
class Store {
 public:
  virtual ~Store() = default;
  virtual void set(const std::string& key, const std::vector<char>& data) = 0;
  virtual std::vector<char> get(const std::string& key) = 0;
  virtual void wait(const std::vector<std::string>& keys) = 0;
  virtual void wait(
      const std::vector<std::string>& keys,
      const std::chrono::milliseconds& timeout) = 0;
};
}  // namespace rendezvous
}  // namespace gloo
