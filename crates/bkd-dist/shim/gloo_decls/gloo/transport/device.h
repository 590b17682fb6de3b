// Declaration-only stand-in for Gloo's <gloo/transport/device.h>; see
// ../context.h. Devices and buffers are only named through smart pointers.
#pragma once
namespace gloo {
namespace transport {
class Device;
class UnboundBuffer;
} // namespace transport
} // namespace gloo
