// Host stand-in for ESP-IDF's esp_random.h: a fixed pseudo-random sequence (world.cpp).
#pragma once
#include "../world.h"
inline uint32_t esp_random() { return world_random(); }
