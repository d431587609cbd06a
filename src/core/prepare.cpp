#include <nanobind/nanobind.h>

namespace nb = nanobind;

void bind_prepare(nb::module_& m) { (void)m; }
