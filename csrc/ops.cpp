// Registers torchmpm's operators (schemas in schemas.h). Kernels register per
// dispatch key in cpu/step_cpu.cpp and cuda/step_cuda.cu; fake (meta) kernels
// and the autograd wiring live in torchmpm/_ops.py.
#include <Python.h>
#include <torch/library.h>

#include <string>
#include <vector>

#include "schemas.h"
#include "torchmpm/colliders.h"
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
// The kernels' collider layout (checked against the shape classes of
// torchmpm/colliders/), one entry a line: "row FIELD OFFSET SIZE" for the packed
// row, "kind NAME ID" for each kind, "field KIND FIELD OFFSET SIZE" for each
// kind's shape fields (offsets from the row's shape fields).
std::vector<std::string> collider_layout() {
  using std::to_string;
  std::vector<std::string> out;
#define TORCHMPM_ROW_LINE(constant, field, offset, size) \
  out.push_back("row " #field " " + to_string(offset) + " " + to_string(size));
  TORCHMPM_COLLIDER_ROW(TORCHMPM_ROW_LINE)
#undef TORCHMPM_ROW_LINE
  std::vector<std::string> kind_names(torchmpm::kColliderKindCount);
#define TORCHMPM_KIND_LINE(e, id, name) \
  kind_names[id] = name;                 \
  out.push_back(std::string("kind ") + name + " " + to_string(id));
  TORCHMPM_COLLIDER_KINDS(TORCHMPM_KIND_LINE)
#undef TORCHMPM_KIND_LINE
#define TORCHMPM_FIELD_LINE(kind, field, offset, size) \
  out.push_back("field " + kind_names[torchmpm::kind] + " " #field " " + to_string(offset) + " " + to_string(size));
  TORCHMPM_COLLIDER_FIELDS(TORCHMPM_FIELD_LINE)
#undef TORCHMPM_FIELD_LINE
  return out;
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
  m.def("collider_layout() -> str[]", &collider_layout);
}

// Importing torchmpm._C runs the registrations above; the module itself is empty.
static struct PyModuleDef torchmpm_module = {PyModuleDef_HEAD_INIT, "_C", nullptr, -1, nullptr};
PyMODINIT_FUNC PyInit__C(void) { return PyModule_Create(&torchmpm_module); }
