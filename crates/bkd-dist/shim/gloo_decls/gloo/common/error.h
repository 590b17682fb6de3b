// Declaration-only stand-in for Gloo's <gloo/common/error.h>; see ../context.h.
#pragma once
