// Host stand-in for ESP-IDF's esp_heap_caps.h: the largest internal block is a world setting.
#pragma once
#include <stdlib.h>
#include "../world.h"
#define MALLOC_CAP_8BIT (1 << 2)
#define MALLOC_CAP_INTERNAL (1 << 11)
inline size_t heap_caps_get_largest_free_block(uint32_t) { return world_largest_internal_block(); }
inline void* heap_caps_aligned_alloc(size_t alignment, size_t size, uint32_t) {
  if (size > world_largest_internal_block()) return nullptr;
  return aligned_alloc(alignment, (size + alignment - 1) / alignment * alignment);
}
