#include <nanobind/nanobind.h>

namespace nb = nanobind;

void bind_loop(nb::module_& m) { (void)m; }
