// Seeded random streams that belong to one caller, as a C ABI for `random_stream.rs`.
// tch binds only torch's global generators, which every thread of a process shares: a
// draw on one thread moves the stream another thread reseeded, so two things seeded the
// same way in one process (two tests, an evaluation beside a training step) would not
// draw the same numbers. A stream here is a generator of its own, of the device's kind.
//
// Invariant: a stream made with seed s for a device draws exactly what torch's default
// generator of that device draws after `manual_seed(s)` (a copy of the default
// generator's kind, reseeded), so code moved from the global generator onto a stream
// keeps its numbers.

#include <ATen/ATen.h>
#include <ATen/Context.h>

#include <cstdint>
#include <cstring>
#include <exception>
#include <mutex>
#include <string>

namespace {

void write_error(char* error, size_t capacity, const std::string& message) {
  if (error == nullptr || capacity == 0) {
    return;
  }
  size_t n = message.size() < capacity - 1 ? message.size() : capacity - 1;
  std::memcpy(error, message.data(), n);
  error[n] = 0;
}

}  // namespace

extern "C" {

// A new stream for the device of `like` (an at::Tensor*), seeded with `seed`; null and
// the reason in `error` when the device has no generator.
void* avatargen_stream_new(void* like, uint64_t seed, char* error, size_t capacity) {
  try {
    const at::Tensor& tensor = *static_cast<at::Tensor*>(like);
    at::Generator global = at::globalContext().defaultGenerator(tensor.device());
    at::Generator own;
    {
      // Another thread may be drawing from the default generator while it is copied.
      std::lock_guard<std::mutex> lock(global.mutex());
      own = global.clone();
    }
    own.set_current_seed(seed);
    return new at::Generator(std::move(own));
  } catch (const std::exception& e) {
    write_error(error, capacity, e.what());
  } catch (...) {
    write_error(error, capacity, "unknown C++ exception from ATen");
  }
  return nullptr;
}

void avatargen_stream_free(void* stream) { delete static_cast<at::Generator*>(stream); }

// Fills `tensor` (an at::Tensor*, on the stream's device) in place from the stream:
// U[0, 1) when `normal` is 0, N(0, 1) otherwise, as torch.rand and torch.randn do.
// 0, or -1 with the reason in `error`.
int avatargen_stream_fill(void* stream, void* tensor, int normal, char* error, size_t capacity) {
  try {
    at::Generator& generator = *static_cast<at::Generator*>(stream);
    at::Tensor& t = *static_cast<at::Tensor*>(tensor);
    if (normal != 0) {
      t.normal_(0.0, 1.0, generator);
    } else {
      t.uniform_(0.0, 1.0, generator);
    }
    return 0;
  } catch (const std::exception& e) {
    write_error(error, capacity, e.what());
  } catch (...) {
    write_error(error, capacity, "unknown C++ exception from ATen");
  }
  return -1;
}

}  // extern "C"
