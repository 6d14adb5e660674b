// Registers torchmpm's operators (schemas in schemas.h). Kernels register per
// dispatch key in cpu/step_cpu.cpp and cuda/step_cuda.cu; fake (meta) kernels
// and the autograd wiring live in torchmpm/ops/step_op.py.
#include <Python.h>
#include <torch/library.h>

#include <string>
#include <vector>

#include "schemas.h"
#include "torchmpm/colliders.h"
#include "torchmpm/materials.h"
#include "torchmpm/plasticity.h"

#ifndef TORCHMPM_SOURCE_HASH
#define TORCHMPM_SOURCE_HASH "unknown"
#endif

namespace {
std::string build_hash() { return TORCHMPM_SOURCE_HASH; }
// The kernels' material table in id order, column by column (checked against
// torchmpm/materials/table.py at load), and the packed plastic parameters' layout.
std::vector<std::string> material_names() {
#define TORCHMPM_MATERIAL_NAME(e, name, kind, n_params, lanes) name,
  return {TORCHMPM_MATERIALS(TORCHMPM_MATERIAL_NAME)};
#undef TORCHMPM_MATERIAL_NAME
}
std::vector<std::string> material_kinds() {
#define TORCHMPM_MATERIAL_KIND_NAME(e, name, kind, n_params, lanes) kind == torchmpm::kPlastic ? "plastic" : "elastic",
  using torchmpm::kElastic;
  using torchmpm::kPlastic;
  return {TORCHMPM_MATERIALS(TORCHMPM_MATERIAL_KIND_NAME)};
#undef TORCHMPM_MATERIAL_KIND_NAME
}
std::vector<int64_t> material_param_counts() {
#define TORCHMPM_MATERIAL_NPARAMS(e, name, kind, n_params, lanes) n_params,
  return {TORCHMPM_MATERIALS(TORCHMPM_MATERIAL_NPARAMS)};
#undef TORCHMPM_MATERIAL_NPARAMS
}
std::vector<int64_t> material_lane_paths() {  // 1: the CPU's SIMD lanes have the model's stress
#define TORCHMPM_MATERIAL_LANE(e, name, kind, n_params, lanes) int64_t(lanes),
  return {TORCHMPM_MATERIALS(TORCHMPM_MATERIAL_LANE)};
#undef TORCHMPM_MATERIAL_LANE
}
std::vector<std::string> plastic_param_names() {
#define TORCHMPM_PLASTIC_NAME(f) #f,
  return {TORCHMPM_PLASTIC_PARAMS(TORCHMPM_PLASTIC_NAME)};
#undef TORCHMPM_PLASTIC_NAME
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
  m.def(torchmpm::schema::kBodyPoseUpdate);
  m.def(torchmpm::schema::kBodyPoseUpdateBackward);
  m.def(torchmpm::schema::kBodyUpdate);
  m.def(torchmpm::schema::kBodyUpdateBackward);
  m.def("build_hash() -> str", &build_hash);
  m.def("built_with_cuda() -> bool", &built_with_cuda);
  m.def("material_names() -> str[]", &material_names);
  m.def("material_kinds() -> str[]", &material_kinds);
  m.def("material_param_counts() -> int[]", &material_param_counts);
  m.def("material_lane_paths() -> int[]", &material_lane_paths);
  m.def("plastic_param_names() -> str[]", &plastic_param_names);
  m.def("collider_layout() -> str[]", &collider_layout);
}

// Importing torchmpm._C runs the registrations above; the module itself is empty.
static struct PyModuleDef torchmpm_module = {PyModuleDef_HEAD_INIT, "_C", nullptr, -1, nullptr};
PyMODINIT_FUNC PyInit__C(void) { return PyModule_Create(&torchmpm_module); }
