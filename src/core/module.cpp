// registration._core: the nanobind module. Each part binds its own functions (bind_<part> in
// src/core/<part>.cpp); CMakeLists.txt's CORE_PARTS says which parts a build has.
#include <nanobind/nanobind.h>

#include "matcher.hpp"

namespace nb = nanobind;

void bind_association(nb::module_& m);  // association.cpp: the kd-tree, gates, mutual check, trimming
void bind_loop(nb::module_& m);         // loop.cpp: one pyramid level of our loop
void bind_prepare(nb::module_& m);      // prepare.cpp: voxels, Morton order, normals
void bind_projective(nb::module_& m);   // projective.cpp: beam and range-image matchers
void bind_scene(nb::module_& m);        // scene.cpp: the scene profile of a cloud

NB_MODULE(_core, m) {
  m.doc() = "The compiled core of registration: our loop and preparation (numpy reference: REGISTRATION_PURE_PYTHON=1)";
  m.attr("ABI") = 1;  // bumped when a signature the Python side calls changes
  // the base of every matcher the loop can take (kd-tree, projective); bound first, so that
  // each part can derive from it
  nb::class_<regcore::Matcher>(m, "Matcher")
      .def_prop_ro("dim", &regcore::Matcher::dim)
      .def("__len__", &regcore::Matcher::size);
#ifdef REGCORE_HAS_ASSOCIATION
  bind_association(m);
#endif
#ifdef REGCORE_HAS_LOOP
  bind_loop(m);
#endif
#ifdef REGCORE_HAS_PREPARE
  bind_prepare(m);
#endif
#ifdef REGCORE_HAS_PROJECTIVE
  bind_projective(m);
#endif
#ifdef REGCORE_HAS_SCENE
  bind_scene(m);
#endif
}
