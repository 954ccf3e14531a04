// Host stand-in for TFLite's schema: a model is the flatbuffer's bytes; the host reads them there.
// version() reads the root table's first field (Model.version, uint32) as flatbuffers does: the
// root offset, the table's vtable, the field's offset in it (absent: 0). fail:model_version makes
// it read one more than the file says (a model of another schema).
#pragma once
#include <stdint.h>
#include <string.h>

#include "../world.h"

namespace tflite {
struct Model {
  uint32_t version() const {
    const uint8_t* bytes = reinterpret_cast<const uint8_t*>(this);
    uint32_t root, version = 0;
    int32_t to_vtable;
    uint16_t vtable_size, field = 0;
    memcpy(&root, bytes, 4);
    memcpy(&to_vtable, bytes + root, 4);
    const uint8_t* vtable = bytes + root - to_vtable;
    memcpy(&vtable_size, vtable, 2);
    if (vtable_size >= 6) memcpy(&field, vtable + 4, 2);
    if (field) memcpy(&version, bytes + root + field, 4);
    return world_fails("model_version") ? version + 1 : version;
  }
};
inline const Model* GetModel(const void* buffer) { return static_cast<const Model*>(buffer); }
}  // namespace tflite
