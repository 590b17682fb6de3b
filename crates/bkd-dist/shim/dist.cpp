// bkd-dist's C shim over libtorch's c10d (docs/distributed.md).
//
// Every function returns nullptr on success or a malloc'd, NUL-terminated
// error message that the caller frees with bkd_dist_free_error; no C++
// exception ever crosses into Rust. Tensors come in as tch's raw handles,
// which are `torch::Tensor*` (torch-sys's libtch/torch_api.h:
// `typedef torch::Tensor *tensor;`).

#define USE_C10D_GLOO 1
#include <torch/csrc/distributed/c10d/ProcessGroupGloo.hpp>
#include <torch/csrc/distributed/c10d/TCPStore.hpp>
#include <torch/torch.h>

#include <chrono>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <exception>
#include <string>
#include <vector>

namespace {

struct Group {
  c10::intrusive_ptr<c10d::Store> store;
  c10::intrusive_ptr<c10d::Backend> backend;
  std::chrono::milliseconds timeout;
};

char* dup(const std::string& s) {
  char* out = static_cast<char*>(std::malloc(s.size() + 1));
  if (out != nullptr) {
    std::memcpy(out, s.c_str(), s.size() + 1);
  }
  return out;
}

template <typename F>
char* guarded(const char* what, F&& f) {
  try {
    f();
    return nullptr;
  } catch (const c10::Error& e) {
    return dup(std::string(what) + ": " + e.what_without_backtrace());
  } catch (const std::exception& e) {
    return dup(std::string(what) + ": " + e.what());
  } catch (...) {
    return dup(std::string(what) + ": unknown C++ exception");
  }
}

void wait(Group* g, const c10::intrusive_ptr<c10d::Work>& work) {
  // Gloo applies the group's timeout to every collective itself; the wait
  // bound is a second line of defence (a peer that stops answering without
  // closing its sockets).
  work->wait(g->timeout);
}

} // namespace

extern "C" {

typedef struct Group bkd_dist_group;

void bkd_dist_free_error(char* e) {
  std::free(e);
}

// Rendezvous through a TCPStore at host:port (rank 0 serves it), then a
// Gloo process group over it. `device_host`/`device_iface`: where this
// rank's Gloo device binds — an interface name (GLOO_SOCKET_IFNAME) wins,
// else a host name/address, else libtorch's default (this machine's
// host name, falling back to loopback).
char* bkd_dist_new_gloo(
    const char* host,
    uint16_t port,
    int32_t rank,
    int32_t world,
    int64_t timeout_ms,
    const char* device_iface,
    const char* device_host,
    int32_t threads,
    bkd_dist_group** out) {
  *out = nullptr;
  return guarded("c10d gloo init", [&] {
    auto timeout = std::chrono::milliseconds(timeout_ms);
    c10d::TCPStoreOptions so;
    so.port = port;
    so.isServer = rank == 0;
    so.numWorkers = static_cast<size_t>(world);
    so.waitWorkers = true;
    so.timeout = timeout;
    auto store = c10::make_intrusive<c10d::TCPStore>(std::string(host), so);
    auto opts = c10d::ProcessGroupGloo::Options::create(timeout);
    if (device_iface != nullptr && device_iface[0] != '\0') {
      opts->devices.push_back(
          c10d::ProcessGroupGloo::createDeviceForInterface(device_iface));
    } else if (device_host != nullptr && device_host[0] != '\0') {
      opts->devices.push_back(
          c10d::ProcessGroupGloo::createDeviceForHostname(device_host));
    } else {
      opts->devices.push_back(c10d::ProcessGroupGloo::createDefaultDevice());
    }
    if (threads > 0) {
      opts->threads = threads;
    }
    auto pg = c10::make_intrusive<c10d::ProcessGroupGloo>(
        c10::static_intrusive_pointer_cast<c10d::Store>(store),
        rank,
        world,
        opts);
    auto* g = new Group();
    g->store = store;
    g->backend = pg;
    g->timeout = timeout;
    *out = g;
  });
}

// In-place sum of `t` over all ranks (every rank passes a tensor of the
// same shape and dtype).
char* bkd_dist_allreduce_sum(bkd_dist_group* g, torch::Tensor* t) {
  return guarded("c10d allreduce", [&] {
    std::vector<at::Tensor> ts{*t};
    c10d::AllreduceOptions o;
    o.reduceOp = c10d::ReduceOp::SUM;
    o.timeout = g->timeout;
    wait(g, g->backend->allreduce(ts, o));
  });
}

// Overwrites `t` on every rank with rank `root`'s `t`.
char* bkd_dist_broadcast(bkd_dist_group* g, torch::Tensor* t, int32_t root) {
  return guarded("c10d broadcast", [&] {
    std::vector<at::Tensor> ts{*t};
    c10d::BroadcastOptions o;
    o.rootRank = root;
    o.rootTensor = 0;
    o.timeout = g->timeout;
    wait(g, g->backend->broadcast(ts, o));
  });
}

// Returns when every rank has entered it (or fails after the timeout).
char* bkd_dist_barrier(bkd_dist_group* g) {
  return guarded("c10d barrier", [&] {
    c10d::BarrierOptions o;
    o.timeout = g->timeout;
    wait(g, g->backend->barrier(o));
  });
}

// Shuts the group down and frees it (the store last).
char* bkd_dist_free(bkd_dist_group* g) {
  if (g == nullptr) {
    return nullptr;
  }
  char* err = guarded("c10d shutdown", [&] { g->backend->shutdown(); });
  try {
    delete g;
  } catch (...) {
  }
  return err;
}

} // extern "C"
