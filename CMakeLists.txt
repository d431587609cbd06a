# The compiled core, registration._core (C++17, nanobind), built by scikit-build-core from
# pyproject.toml. One call runs a whole pyramid level of our loop (src/core/loop.cpp); the
# preparation (voxels, Morton order, normals) and the projective matchers are beside it.
# The numpy loop stays the reference: REGISTRATION_PURE_PYTHON=1 forces it (README, "Compiled core").
cmake_minimum_required(VERSION 3.18...3.31)
project(registration_core LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Python 3.11 COMPONENTS Interpreter Development.Module REQUIRED)
execute_process(
  COMMAND "${Python_EXECUTABLE}" -m nanobind --cmake_dir
  OUTPUT_STRIP_TRAILING_WHITESPACE OUTPUT_VARIABLE nanobind_ROOT)
find_package(nanobind CONFIG REQUIRED)
# Eigen: the small fixed-size algebra (6x6 systems, their symmetric eigen-decomposition)
find_package(Eigen3 3.3 NO_MODULE)
if(NOT Eigen3_FOUND)
  message(FATAL_ERROR "the compiled core needs the Eigen 3.3+ headers: apt-get install libeigen3-dev (Debian), dnf install eigen3-devel (Fedora/RHEL), or set Eigen3_DIR")
endif()
find_package(OpenMP)

# The parts of the module, one source file each (src/core/<part>.cpp, which binds its functions
# in bind_<part>). A developer's build may compile some of them only: -DCORE_PARTS="association".
set(CORE_PARTS "association;loop;prepare;projective;scene" CACHE STRING "the parts of _core to build")
set(core_sources src/core/module.cpp)
set(core_defs "")
foreach(part IN LISTS CORE_PARTS)
  list(APPEND core_sources src/core/${part}.cpp)
  string(TOUPPER "${part}" PART)
  list(APPEND core_defs REGCORE_HAS_${PART})
endforeach()

nanobind_add_module(_core NB_STATIC ${core_sources})
target_include_directories(_core PRIVATE src/core)
target_compile_definitions(_core PRIVATE ${core_defs})
target_link_libraries(_core PRIVATE Eigen3::Eigen)
if(OpenMP_CXX_FOUND)
  target_link_libraries(_core PRIVATE OpenMP::OpenMP_CXX)
endif()
# No -ffast-math and no -march=native: the core must give the numpy loop's numbers (the tests
# compare poses to 1e-9), and a wheel must run on any x86-64. No FMA contraction either: a fused
# multiply-add rounds differently from numpy's separate multiply and add.
target_compile_options(_core PRIVATE -O3 -ffp-contract=off -Wall -Wextra)

install(TARGETS _core LIBRARY DESTINATION registration)
