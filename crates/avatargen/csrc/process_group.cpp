// The few c10d calls data-parallel training needs (rendezvous on a TCPStore, a Gloo or
// NCCL process group, all-reduce, broadcast, barrier), as a C ABI for
// `training/distributed/ffi.rs`. tch does not bind c10d.
//
// Every function catches what c10d throws and hands back its message: a peer that dies
// or a collective that times out must end the job with a sentence, not abort the
// process from inside a C++ exception crossing the FFI boundary.

#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>
#ifdef AVATARGEN_WITH_NCCL
#include <torch/csrc/distributed/c10d/ProcessGroupNCCL.hpp>
#endif

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

namespace {

// TCPStore's client calls wait on the server's reply with no timeout of their own (only
// `wait` has one), and hold the client's lock while they wait. When rank 0, which serves
// the store, is stopped or frozen, any call may therefore block for good. So the two
// things that talk to the store while a job may be failing, the heartbeat and the
// diagnosis of a failed collective, each have their own client (`clone()`), never the
// one the process group uses, and neither is ever waited on without a bound: a thread
// still blocked when its bound passes is left behind (detached), owning everything it
// touches, and ends with the process.

// A counter in the store that a thread of each rank raises every `period`: a rank whose
// counter stands still is stopped or frozen as a whole, whatever collective it last
// entered.
class Heartbeat {
 public:
  Heartbeat(c10::intrusive_ptr<c10d::Store> own_client, int rank, std::chrono::milliseconds period)
      : state_(std::make_shared<State>()), period_(period) {
    std::thread([state = state_, store = std::move(own_client), rank, period] {
      std::string key = "avatargen/alive/" + std::to_string(rank);
      std::unique_lock<std::mutex> lock(state->mutex);
      while (!state->stopping) {
        lock.unlock();
        bool answered = true;
        try {
          store->add(key, 1);
        } catch (...) {
          // The store is gone (rank 0 ended): nobody is left to read the beats.
          answered = false;
        }
        lock.lock();
        if (!answered) {
          break;
        }
        state->wake.wait_for(lock, period, [&] { return state->stopping; });
      }
      state->ended = true;
      state->wake.notify_all();
    }).detach();
  }

  // Stops the beat; waits for it a few periods at most (a beat blocked on a frozen
  // store never returns, and the thread then ends with the process).
  ~Heartbeat() {
    std::unique_lock<std::mutex> lock(state_->mutex);
    state_->stopping = true;
    state_->wake.notify_all();
    state_->wake.wait_for(lock, 4 * period_, [&] { return state_->ended; });
  }

 private:
  struct State {
    std::mutex mutex;
    std::condition_variable wake;
    bool stopping = false;
    bool ended = false;
  };
  std::shared_ptr<State> state_;
  std::chrono::milliseconds period_;
};

// Reads of the store for a failed collective's diagnosis, each bounded. After one read
// has not answered in time the reader's client is blocked for good, so every later read
// answers "no answer" at once.
class BoundedReader {
 public:
  explicit BoundedReader(c10::intrusive_ptr<c10d::Store> own_client)
      : client_(std::move(own_client)) {}

  enum class Outcome { Found, Absent, Failed, NoAnswer };

  Outcome read(const std::string& key, std::chrono::milliseconds bound, std::string& value,
               std::string& error) {
    if (stuck_) {
      error = "the job's store did not answer an earlier read";
      return Outcome::NoAnswer;
    }
    struct Slot {
      std::mutex mutex;
      std::condition_variable done;
      bool finished = false;
      Outcome outcome = Outcome::Failed;
      std::string value;
      std::string error;
    };
    auto slot = std::make_shared<Slot>();
    std::thread([slot, client = client_, key] {
      Outcome outcome = Outcome::Absent;
      std::string value;
      std::string error;
      try {
        if (client->check({key})) {
          auto bytes = client->get(key);
          value.assign(bytes.begin(), bytes.end());
          outcome = Outcome::Found;
        }
      } catch (const std::exception& e) {
        outcome = Outcome::Failed;
        error = e.what();
      } catch (...) {
        outcome = Outcome::Failed;
        error = "unknown C++ exception from the store";
      }
      std::lock_guard<std::mutex> lock(slot->mutex);
      slot->outcome = outcome;
      slot->value = std::move(value);
      slot->error = std::move(error);
      slot->finished = true;
      slot->done.notify_all();
    }).detach();
    std::unique_lock<std::mutex> lock(slot->mutex);
    if (!slot->done.wait_for(lock, bound, [&] { return slot->finished; })) {
      stuck_ = true;
      error = "the job's store did not answer within " + std::to_string(bound.count()) + " ms";
      return Outcome::NoAnswer;
    }
    value = slot->value;
    error = slot->error;
    return slot->outcome;
  }

 private:
  c10::intrusive_ptr<c10d::Store> client_;
  bool stuck_ = false;
};

struct Group {
  c10::intrusive_ptr<c10d::Store> store;
  c10::intrusive_ptr<c10d::Backend> backend;
  std::chrono::milliseconds timeout;
  std::unique_ptr<Heartbeat> heartbeat;
  std::unique_ptr<BoundedReader> reader;
};

void write_error(char* error, size_t capacity, const std::string& message) {
  if (error == nullptr || capacity == 0) {
    return;
  }
  size_t n = message.size() < capacity - 1 ? message.size() : capacity - 1;
  std::memcpy(error, message.data(), n);
  error[n] = '\0';
}

// Runs `body`, turning any exception into a message and the return value -1.
template <typename Body>
int guarded(char* error, size_t capacity, Body body) {
  try {
    body();
    return 0;
  } catch (const std::exception& e) {
    write_error(error, capacity, e.what());
  } catch (...) {
    write_error(error, capacity, "unknown C++ exception from c10d");
  }
  return -1;
}

bool is_loopback(const std::string& address) {
  return address == "localhost" || address.rfind("127.", 0) == 0 || address == "::1";
}

// torch.distributed's own choice of Gloo device: the interface GLOO_SOCKET_IFNAME
// names, else the address this host's name resolves to (falling back to loopback). A
// job whose master is on loopback is on one machine, so loopback serves every rank.
std::shared_ptr<gloo::transport::Device> gloo_device(const std::string& master) {
  const char* interface = std::getenv("GLOO_SOCKET_IFNAME");
  if (interface != nullptr && interface[0] != '\0') {
    return c10d::ProcessGroupGloo::createDeviceForInterface(interface);
  }
  if (is_loopback(master)) {
    return c10d::ProcessGroupGloo::createDeviceForHostname("127.0.0.1");
  }
  return c10d::ProcessGroupGloo::createDefaultDevice();
}

Group* as_group(void* group) { return static_cast<Group*>(group); }

}  // namespace

extern "C" {

int avatargen_pg_has_nccl() {
#ifdef AVATARGEN_WITH_NCCL
  return 1;
#else
  return 0;
#endif
}

// A process group of `world` ranks meeting at master:port (rank 0 serves the store).
// `backend` is "gloo" or "nccl". From here on the rank beats every `heartbeat_ms` in
// the key "avatargen/alive/<rank>". Returns null and writes `error` on failure.
void* avatargen_pg_create(const char* backend, const char* master, int port, int rank,
                          int world, int64_t timeout_ms, int64_t heartbeat_ms, char* error,
                          size_t capacity) {
  Group* created = nullptr;
  int status = guarded(error, capacity, [&] {
    std::string which(backend);
    std::string address(master);
    auto timeout = std::chrono::milliseconds(timeout_ms);
    c10d::TCPStoreOptions store_options;
    store_options.port = static_cast<std::uint16_t>(port);
    store_options.isServer = rank == 0;
    store_options.numWorkers = static_cast<std::size_t>(world);
    store_options.waitWorkers = true;
    store_options.timeout = timeout;
    auto store = c10::make_intrusive<c10d::TCPStore>(address, store_options);
    c10::intrusive_ptr<c10d::Backend> group;
    if (which == "gloo") {
      auto options = c10d::ProcessGroupGloo::Options::create(timeout);
      options->devices.push_back(gloo_device(address));
      group = c10::make_intrusive<c10d::ProcessGroupGloo>(store, rank, world, options);
    } else if (which == "nccl") {
#ifdef AVATARGEN_WITH_NCCL
      auto options = c10d::ProcessGroupNCCL::Options::create();
      options->timeout = timeout;
      group = c10::make_intrusive<c10d::ProcessGroupNCCL>(store, rank, world, options);
#else
      throw std::runtime_error(
          "this build has no NCCL (libtorch_cuda or NCCL's headers were missing when it "
          "was compiled)");
#endif
    } else {
      throw std::runtime_error("unknown backend `" + which + "` (gloo or nccl)");
    }
    auto heartbeat = std::make_unique<Heartbeat>(store->clone(), rank,
                                                 std::chrono::milliseconds(heartbeat_ms));
    auto reader = std::make_unique<BoundedReader>(store->clone());
    created = new Group{store, group, timeout, std::move(heartbeat), std::move(reader)};
  });
  return status == 0 ? created : nullptr;
}

void avatargen_pg_destroy(void* group) { delete as_group(group); }

// Sums `tensor` (an at::Tensor*, contiguous) over the ranks, in place.
int avatargen_pg_all_reduce_sum(void* group, void* tensor, char* error, size_t capacity) {
  return guarded(error, capacity, [&] {
    Group* g = as_group(group);
    std::vector<at::Tensor> tensors{*static_cast<at::Tensor*>(tensor)};
    c10d::AllreduceOptions options;
    options.reduceOp = c10d::ReduceOp::SUM;
    options.timeout = g->timeout;
    g->backend->allreduce(tensors, options)->wait(g->timeout);
  });
}

// Replaces `tensor` on every rank by rank `root`'s.
int avatargen_pg_broadcast(void* group, void* tensor, int root, char* error, size_t capacity) {
  return guarded(error, capacity, [&] {
    Group* g = as_group(group);
    std::vector<at::Tensor> tensors{*static_cast<at::Tensor*>(tensor)};
    c10d::BroadcastOptions options;
    options.rootRank = root;
    options.timeout = g->timeout;
    g->backend->broadcast(tensors, options)->wait(g->timeout);
  });
}

int avatargen_pg_barrier(void* group, char* error, size_t capacity) {
  return guarded(error, capacity, [&] {
    Group* g = as_group(group);
    c10d::BarrierOptions options;
    options.timeout = g->timeout;
    g->backend->barrier(options)->wait(g->timeout);
  });
}

// Sets `key` in the job's store (progress marks, read back when a collective fails).
int avatargen_pg_store_set(void* group, const char* key, const char* value, char* error,
                           size_t capacity) {
  return guarded(error, capacity, [&] {
    std::string text(value);
    std::vector<uint8_t> bytes(text.begin(), text.end());
    as_group(group)->store->set(key, bytes);
  });
}

// Reads `key` for a diagnosis, waiting at most `bound_ms` for the store: writes its value
// into `value` (NUL-terminated, cut at `value_capacity`) and returns 1; returns 0 when the
// key is not set, -1 when the store failed (gone), -2 when it did not answer in time
// (its server, rank 0, stopped or frozen).
int avatargen_pg_store_get(void* group, const char* key, int64_t bound_ms, char* value,
                           size_t value_capacity, char* error, size_t capacity) {
  int result = -1;
  int status = guarded(error, capacity, [&] {
    std::string text;
    std::string failure;
    switch (as_group(group)->reader->read(key, std::chrono::milliseconds(bound_ms), text,
                                          failure)) {
      case BoundedReader::Outcome::Found:
        write_error(value, value_capacity, text);
        result = 1;
        break;
      case BoundedReader::Outcome::Absent:
        result = 0;
        break;
      case BoundedReader::Outcome::Failed:
        write_error(error, capacity, failure);
        result = -1;
        break;
      case BoundedReader::Outcome::NoAnswer:
        write_error(error, capacity, failure);
        result = -2;
        break;
    }
  });
  return status == 0 ? result : -1;
}

}  // extern "C"
