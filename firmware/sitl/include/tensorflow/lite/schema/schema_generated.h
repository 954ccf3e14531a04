// Host stand-in for TFLite's schema: a model is the flatbuffer's bytes; the host reads them there.
#pragma once
namespace tflite {
struct Model;
inline const Model* GetModel(const void* buffer) { return static_cast<const Model*>(buffer); }
}  // namespace tflite
