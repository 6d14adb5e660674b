// Registers torchmpm's operators (schemas in schemas.h). Kernels register per
// dispatch key in cpu/step_cpu.cpp and cuda/step_cuda.cu; fake (meta) kernels
// and the autograd wiring live in torchmpm/_ops.py.
#include <Python.h>
#include <torch/library.h>

#include <string>
#include <vector>

#include "schemas.h"
#include "torchmpm/materials.h"

#ifndef TORCHMPM_SOURCE_HASH
#define TORCHMPM_SOURCE_HASH "unknown"
#endif

namespace {
std::string build_hash() { return TORCHMPM_SOURCE_HASH; }
// The kernels' material table in id order (checked against torchmpm/materials.py).
std::vector<std::string> material_names() {
#define TORCHMPM_MATERIAL_NAME(e, name) name,
  return {TORCHMPM_MATERIALS(TORCHMPM_MATERIAL_NAME)};
#undef TORCHMPM_MATERIAL_NAME
}
bool built_with_cuda() {
#ifdef TORCHMPM_WITH_CUDA
  return true;
#else
  return false;
#endif
}
}  // namespace

TORCH_LIBRARY(torchmpm, m) {
  m.def(torchmpm::schema::kStepForward);
  m.def(torchmpm::schema::kStepBackward);
  m.def(torchmpm::schema::kActuationStress);
  m.def(torchmpm::schema::kActuationStressBackward);
  m.def(torchmpm::schema::kOpenLoopRollout);
  m.def(torchmpm::schema::kOpenLoopRolloutBackward);
  m.def("build_hash() -> str", &build_hash);
  m.def("built_with_cuda() -> bool", &built_with_cuda);
  m.def("material_names() -> str[]", &material_names);
}

// Importing torchmpm._C runs the registrations above; the module itself is empty.
static struct PyModuleDef torchmpm_module = {PyModuleDef_HEAD_INIT, "_C", nullptr, -1, nullptr};
PyMODINIT_FUNC PyInit__C(void) { return PyModule_Create(&torchmpm_module); }
