#include <nanobind/nanobind.h>

namespace nb = nanobind;

void bind_association(nb::module_& m) { (void)m; }
