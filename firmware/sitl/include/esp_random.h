// Host stand-in for ESP-IDF's esp_random.h: a fixed pseudo-random sequence (world.cpp). loop()
// draws one number a step, just before its link check, decision and observation: the budget's
// "decide" (their computation, which makes no call that could count it) is charged here.
#pragma once
#include "../world.h"
inline uint32_t esp_random() { world_cost(SITL_COST_decide); return world_random(); }
