// Declaration-only stand-in for Gloo's <gloo/rendezvous/store.h>; see
// ../context.h. ProcessGroupGloo.hpp defines GlooStore (an adapter the
// shim never constructs) as a subclass, so the base must be a complete
// class declaring the virtual functions GlooStore overrides. The v2 store
// API is left out (GLOO_STORE_HAS_STORE_V2 undefined), which only removes
// GlooStore's overrides of it from this translation unit.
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
} // namespace rendezvous
} // namespace gloo
