// Host stand-in for TFLite Micro's interpreter: Invoke hands the int8 input to the host, which
// runs the same model bytes in the tflite-micro Python package (the same kernels) and returns the
// output; it costs the budget's inference time, from flash or from internal RAM by the model's
// address. AllocateTensors fails when the arena given is smaller than the model needs (measured
// by the host's TFLM, deploy.arena_bytes, at each boot: an upper bound for the chip's 4-byte
// pointers), as TFLM's allocator does; arena_used_bytes is that need.
#pragma once
#include "tensorflow/lite/c/common.h"
#include "tensorflow/lite/micro/micro_mutable_op_resolver.h"
#include "tensorflow/lite/schema/schema_generated.h"
#include "../world.h"
#include "model_data.h"

namespace tflite {
class MicroInterpreter {
 public:
  MicroInterpreter(const Model* model, const MicroOpResolver& resolver, uint8_t* arena,
                   size_t arena_bytes)
      : model_(model), resolver_(resolver), arena_bytes_(arena_bytes) {
    (void)arena;
    input_.data.int8 = input_bytes_;
    output_.data.int8 = output_bytes_;
  }
  TfLiteStatus AllocateTensors() {
    allocated_ = resolver_.ops > 0 && arena_bytes_ > 0 && arena_bytes_ >= world_arena_needed();
    return allocated_ ? kTfLiteOk : kTfLiteError;
  }
  TfLiteTensor* input(size_t) { return &input_; }
  TfLiteTensor* output(size_t) { return &output_; }
  TfLiteStatus Invoke() {
    if (!allocated_) return kTfLiteError;
    world_infer(model_, input_bytes_, output_bytes_);
    const bool in_flash = (const void*)model_ == (const void*)g_rock_model;
    world_cost(in_flash ? SITL_COST_inference_flash : SITL_COST_inference_ram);
    return kTfLiteOk;
  }
  size_t arena_used_bytes() const { return world_arena_needed(); }
 private:
  const Model* model_;
  const MicroOpResolver& resolver_;
  size_t arena_bytes_;
  bool allocated_ = false;
  TfLiteTensor input_, output_;
  int8_t input_bytes_[64] = {0}, output_bytes_[4] = {0};
};
}  // namespace tflite
