// Host stand-in for TFLite Micro's op resolver: counts the ops registered (at most N, as TFLM).
#pragma once
#include "tensorflow/lite/c/common.h"
namespace tflite {
class MicroOpResolver {
 public:
  int ops = 0;
};
template <unsigned N>
class MicroMutableOpResolver : public MicroOpResolver {
 public:
  TfLiteStatus AddFullyConnected() { return add(); }
  TfLiteStatus AddRelu() { return add(); }
  TfLiteStatus AddTanh() { return add(); }
 private:
  TfLiteStatus add() { if (ops >= (int)N) return kTfLiteError; ++ops; return kTfLiteOk; }
};
}  // namespace tflite
