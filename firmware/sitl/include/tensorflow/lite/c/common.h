// Host stand-in for TensorFlow Lite Micro's status and tensor types (only the int8 data pointer).
#pragma once
#include <stddef.h>
#include <stdint.h>
typedef enum { kTfLiteOk = 0, kTfLiteError = 1 } TfLiteStatus;
typedef struct { union { int8_t* int8; } data; } TfLiteTensor;
