#include <nanobind/nanobind.h>

namespace nb = nanobind;

void bind_projective(nb::module_& m) { (void)m; }
