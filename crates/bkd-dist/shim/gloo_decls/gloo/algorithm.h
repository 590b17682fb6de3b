// Declaration-only stand-in for Gloo's <gloo/algorithm.h>; see context.h.
#pragma once
#include "gloo/context.h"
