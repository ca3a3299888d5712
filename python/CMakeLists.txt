# The Python module `cider` (docs/python.md): the C++ extension cider._cider (pybind11) and the
# pure-Python layer cider/__init__.py, laid out as a package in build/python/cider (what the
# tests import) and installed under PREFIX/lib/python3/dist-packages/cider.
# Debian's interpreter, the one Debian's numpy and pytest are installed for (a pyenv or venv
# python3 first on PATH may lack them); -DPython3_EXECUTABLE=... chooses another.
if(NOT Python3_EXECUTABLE AND EXISTS /usr/bin/python3)
  set(Python3_EXECUTABLE /usr/bin/python3)
endif()
find_package(Python3 COMPONENTS Interpreter Development.Module REQUIRED)
set(CIDER_PYTHON ${Python3_EXECUTABLE} PARENT_SCOPE)
find_package(pybind11 REQUIRED)
# NO_EXTRAS: no link-time optimisation of the module (it only forwards to the static libraries).
pybind11_add_module(_cider MODULE NO_EXTRAS src/module.cpp)
target_link_libraries(_cider PRIVATE cider_cli cider_eval)
set(CIDER_PYTHON_PACKAGE ${PROJECT_BINARY_DIR}/python/cider)
set_target_properties(_cider PROPERTIES LIBRARY_OUTPUT_DIRECTORY ${CIDER_PYTHON_PACKAGE})
configure_file(cider/__init__.py ${CIDER_PYTHON_PACKAGE}/__init__.py COPYONLY)

set(CIDER_PYTHON_DEST ${CMAKE_INSTALL_LIBDIR}/python3/dist-packages/cider)
install(TARGETS _cider LIBRARY DESTINATION ${CIDER_PYTHON_DEST})
install(FILES cider/__init__.py DESTINATION ${CIDER_PYTHON_DEST})
