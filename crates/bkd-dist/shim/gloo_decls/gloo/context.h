// Declaration-only stand-in for Gloo's <gloo/context.h>, enough for
// torch/csrc/distributed/c10d/ProcessGroupGloo.hpp to parse. See
// docs/distributed.md ("Why no Gloo headers"): the shim only ever holds Gloo
// objects through std::shared_ptr / std::unique_ptr that libtorch itself
// creates and destroys, so no Gloo type's size or layout enters this
// translation unit, and no member declared here is ever called.
#pragma once
#include <chrono>
namespace gloo {
class Context {
 public:
  // Named by the inline ProcessGroupGloo::setTimeout, which the shim never
  // calls (so it is never emitted here).
  void setTimeout(std::chrono::milliseconds timeout);
};
} // namespace gloo
