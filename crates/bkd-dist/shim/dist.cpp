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
#include <torch/autograd.h>
#include <torch/torch.h>

#ifdef BKD_WITH_NCCL
// build.rs defines BKD_WITH_NCCL (and USE_C10D_NCCL) when it finds the
// CUDA runtime and NCCL headers beside the installed libtorch.
#include <c10/cuda/CUDAFunctions.h>
#include <torch/csrc/distributed/c10d/ProcessGroupNCCL.hpp>
#endif

#include <algorithm>
#include <stdexcept>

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
  // The CUDA device of an NCCL group (its barrier runs there); -1: Gloo.
  int64_t cuda_device = -1;
};

// The rendezvous: rank 0 serves a TCPStore at host:port, every rank
// connects and waits until all `world` ranks have.
c10::intrusive_ptr<c10d::TCPStore> rendezvous(
    const char* host,
    uint16_t port,
    int32_t rank,
    int32_t world,
    std::chrono::milliseconds timeout) {
  c10d::TCPStoreOptions so;
  so.port = port;
  so.isServer = rank == 0;
  so.numWorkers = static_cast<size_t>(world);
  so.waitWorkers = true;
  so.timeout = timeout;
  return c10::make_intrusive<c10d::TCPStore>(std::string(host), so);
}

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


// In-place sum of `t` over the group (any dtype the backend supports).
void allreduce_sum(Group* g, at::Tensor& t) {
  std::vector<at::Tensor> ts{t};
  c10d::AllreduceOptions o;
  o.reduceOp = c10d::ReduceOp::SUM;
  o.timeout = g->timeout;
  wait(g, g->backend->allreduce(ts, o));
}

// The reduced dimensions of an N×C×… input: all but the channel dim 1.
std::vector<int64_t> reduce_dims(const at::Tensor& x) {
  std::vector<int64_t> dims{0};
  for (int64_t d = 2; d < x.dim(); ++d) {
    dims.push_back(d);
  }
  return dims;
}

// `v` ([C]) shaped to broadcast against an N×C×… input.
at::Tensor per_channel(const at::Tensor& v, int64_t dim) {
  std::vector<int64_t> shape(static_cast<size_t>(dim), 1);
  shape[1] = v.size(0);
  return v.view(shape);
}

// Synchronised BatchNorm (training mode) as a libtorch autograd function:
// the batch statistics are those of the union of all ranks' batches, and
// the backward pass all-reduces the two per-channel sums the input
// gradient needs, so W ranks with b samples each compute exactly what one
// process computes with the W·b samples (PyTorch's SyncBatchNorm, without
// its CUDA-only kernels: plain ATen ops, so it runs on any device).
//
// Forward, with n the global count of values per channel:
//   mean = Σx / n, var = Σ(x − mean)² / n (two all-reduces, two-pass),
//   y = (x − mean)·invstd·γ + β, invstd = 1/√(var + ε);
//   running_mean ← (1 − m)·running_mean + m·mean,
//   running_var  ← (1 − m)·running_var  + m·var·n/(n − 1).
// Backward, with x̂ = (x − mean)·invstd and dy the output gradient:
//   s1 = Σ dy, s2 = Σ dy·x̂ (all-reduced), dγ = s2 local, dβ = s1 local,
//   dx = γ·invstd·(dy − s1/n − x̂·s2/n).
// dγ and dβ are this rank's own sums: the data-parallel gradient average
// that follows turns them into the global batch's mean-loss gradient, as
// it does for every other parameter.
struct SyncBatchNormFn : public torch::autograd::Function<SyncBatchNormFn> {
  static at::Tensor forward(
      torch::autograd::AutogradContext* ctx,
      const at::Tensor& x,
      const at::Tensor& weight,
      const at::Tensor& bias,
      const at::Tensor& running_mean,
      const at::Tensor& running_var,
      double momentum,
      double eps,
      int64_t group) {
    auto* g = reinterpret_cast<Group*>(group);
    TORCH_CHECK(x.dim() >= 2, "sync batch norm: input must be N×C×…, got ", x.sizes());
    const int64_t c = x.size(1);
    const auto dims = reduce_dims(x);
    const auto xf = x.to(at::kFloat);
    const auto dbl = xf.options().dtype(at::kDouble);
    // Pass 1: Σx and the count, in one all-reduce.
    auto buf = at::cat(
        {xf.sum(dims).to(at::kDouble),
         at::full({1}, static_cast<double>(x.numel() / std::max<int64_t>(c, 1)), dbl)});
    allreduce_sum(g, buf);
    const double n = buf[c].item<double>();
    TORCH_CHECK(
        n > 1.0,
        "sync batch norm: expected more than 1 value per channel over all ranks, got ",
        n);
    const auto mean = (buf.slice(0, 0, c) / n).to(at::kFloat);
    // Pass 2: Σ(x − mean)².
    const auto xc = xf - per_channel(mean, x.dim());
    auto sq = xc.pow(2).sum(dims).to(at::kDouble);
    allreduce_sum(g, sq);
    const auto var = sq / n;
    const auto invstd = (var + eps).rsqrt().to(at::kFloat);
    const auto xhat = xc * per_channel(invstd, x.dim());
    at::Tensor y = xhat;
    if (weight.defined()) {
      y = y * per_channel(weight.to(at::kFloat), x.dim());
    }
    if (bias.defined()) {
      y = y + per_channel(bias.to(at::kFloat), x.dim());
    }
    if (running_mean.defined()) {
      running_mean.mul_(1.0 - momentum).add_(mean.to(running_mean.scalar_type()), momentum);
    }
    if (running_var.defined()) {
      const auto unbiased = (var * (n / (n - 1.0))).to(running_var.scalar_type());
      running_var.mul_(1.0 - momentum).add_(unbiased, momentum);
    }
    ctx->save_for_backward({xhat, invstd, weight});
    ctx->saved_data["n"] = n;
    ctx->saved_data["group"] = group;
    ctx->saved_data["x_kind"] = static_cast<int64_t>(x.scalar_type());
    ctx->saved_data["bias_kind"] =
        bias.defined() ? static_cast<int64_t>(bias.scalar_type()) : int64_t{-1};
    return y.to(x.scalar_type());
  }

  static torch::autograd::variable_list backward(
      torch::autograd::AutogradContext* ctx,
      torch::autograd::variable_list grad_out) {
    const auto saved = ctx->get_saved_variables();
    const auto& xhat = saved[0];
    const auto& invstd = saved[1];
    const auto& weight = saved[2];
    const double n = ctx->saved_data["n"].toDouble();
    auto* g = reinterpret_cast<Group*>(ctx->saved_data["group"].toInt());
    const auto x_kind = static_cast<at::ScalarType>(ctx->saved_data["x_kind"].toInt());
    const int64_t c = xhat.size(1);
    const auto dims = reduce_dims(xhat);
    const auto dy = grad_out[0].to(at::kFloat);
    const auto s1 = dy.sum(dims);
    const auto s2 = (dy * xhat).sum(dims);
    at::Tensor d_weight, d_bias;
    if (weight.defined()) {
      d_weight = s2.to(weight.scalar_type());
    }
    const int64_t bias_kind = ctx->saved_data["bias_kind"].toInt();
    if (bias_kind >= 0) {
      d_bias = s1.to(static_cast<at::ScalarType>(bias_kind));
    }
    auto buf = at::cat({s1, s2}).to(at::kDouble);
    allreduce_sum(g, buf);
    const auto m1 = per_channel((buf.slice(0, 0, c) / n).to(at::kFloat), xhat.dim());
    const auto m2 = per_channel((buf.slice(0, c, 2 * c) / n).to(at::kFloat), xhat.dim());
    auto scale = invstd;
    if (weight.defined()) {
      scale = scale * weight.to(at::kFloat);
    }
    const auto dx = ((dy - m1 - xhat * m2) * per_channel(scale, xhat.dim())).to(x_kind);
    return {dx, d_weight, d_bias, at::Tensor(), at::Tensor(), at::Tensor(), at::Tensor(),
            at::Tensor()};
  }
};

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
    auto store = rendezvous(host, port, rank, world, timeout);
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

// Rendezvous as bkd_dist_new_gloo, then an NCCL process group whose rank
// works on CUDA device `cuda_device` (made current here). Collectives then
// take CUDA tensors of that device. Without NCCL in this build (build.rs
// found no CUDA/NCCL headers) it fails with a message saying so.
char* bkd_dist_new_nccl(
    const char* host,
    uint16_t port,
    int32_t rank,
    int32_t world,
    int64_t timeout_ms,
    int32_t cuda_device,
    bkd_dist_group** out) {
  *out = nullptr;
  return guarded("c10d nccl init", [&] {
#ifdef BKD_WITH_NCCL
    auto timeout = std::chrono::milliseconds(timeout_ms);
    const auto n = static_cast<int32_t>(c10::cuda::device_count());
    TORCH_CHECK(
        cuda_device >= 0 && cuda_device < n,
        "CUDA device ", cuda_device, " requested, this process sees ", n,
        " CUDA device(s)");
    c10::cuda::set_device(static_cast<c10::DeviceIndex>(cuda_device));
    auto store = rendezvous(host, port, rank, world, timeout);
    auto opts = c10d::ProcessGroupNCCL::Options::create();
    opts->timeout = timeout;
    auto pg = c10::make_intrusive<c10d::ProcessGroupNCCL>(
        c10::static_intrusive_pointer_cast<c10d::Store>(store), rank, world, opts);
    auto* g = new Group();
    g->store = store;
    g->backend = pg;
    g->timeout = timeout;
    g->cuda_device = cuda_device;
    *out = g;
#else
    (void)host;
    (void)port;
    (void)rank;
    (void)world;
    (void)timeout_ms;
    (void)cuda_device;
    throw std::runtime_error(
        "this build of bkd-dist has no NCCL: its build script found no CUDA runtime "
        "and NCCL headers beside libtorch (see docs/distributed.md, \"Building\")");
#endif
  });
}

// 1 when this build has NCCL, else 0.
int32_t bkd_dist_has_nccl() {
#ifdef BKD_WITH_NCCL
  return 1;
#else
  return 0;
#endif
}

// In-place sum of `t` over all ranks (every rank passes a tensor of the
// same shape and dtype).
char* bkd_dist_allreduce_sum(bkd_dist_group* g, torch::Tensor* t) {
  return guarded("c10d allreduce", [&] { allreduce_sum(g, *t); });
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
    if (g->cuda_device >= 0) {
      o.device_ids = {g->cuda_device};
    }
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

// Synchronised BatchNorm in training mode (SyncBatchNormFn above) on an
// N×C×… input; `weight`, `bias`, `running_mean`, `running_var` may be null
// (no affine transform / no running statistics, the latter updated in
// place). `*out` receives a new tensor handle, owned by the caller (tch's
// `Tensor::from_ptr`). The group must outlive the backward pass.
char* bkd_dist_sync_batch_norm(
    bkd_dist_group* g,
    torch::Tensor* x,
    torch::Tensor* weight,
    torch::Tensor* bias,
    torch::Tensor* running_mean,
    torch::Tensor* running_var,
    double momentum,
    double eps,
    torch::Tensor** out) {
  *out = nullptr;
  return guarded("c10d sync batch norm", [&] {
    auto opt = [](torch::Tensor* t) { return t == nullptr ? at::Tensor() : *t; };
    at::Tensor y = SyncBatchNormFn::apply(
        *x,
        opt(weight),
        opt(bias),
        opt(running_mean),
        opt(running_var),
        momentum,
        eps,
        reinterpret_cast<int64_t>(g));
    *out = new torch::Tensor(std::move(y));
  });
}

} // extern "C"
