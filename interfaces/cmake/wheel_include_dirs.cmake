# Injected into every interface package with -DCMAKE_PROJECT_INCLUDE (tools/build_interfaces.sh).
#
# The ROS wheels' exported *_rosidl_generator_pyExport.cmake files name the include directories of the machine
# that built them (/opt/python/cp311-cp311/...). CMake refuses an imported target whose include directory does
# not exist. At the end of the package's top-level CMakeLists (after every find_package), this swaps those two
# paths for this interpreter's on the imported targets in memory; the venv's files are left as they are.
cmake_minimum_required(VERSION 3.19)

function(rbot_fix_wheel_include_dirs)
  get_directory_property(targets IMPORTED_TARGETS)
  foreach(target IN LISTS targets)
    get_target_property(dirs ${target} INTERFACE_INCLUDE_DIRECTORIES)
    if(dirs AND dirs MATCHES "/opt/python/cp311-cp311")
      list(TRANSFORM dirs REPLACE "^/opt/python/cp311-cp311/include/python3\\.11$" "${RBOT_PYTHON_INCLUDE_DIR}")
      list(TRANSFORM dirs REPLACE "^/opt/python/cp311-cp311/.*/numpy/_core/include$" "${RBOT_NUMPY_INCLUDE_DIR}")
      set_target_properties(${target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${dirs}")
    endif()
  endforeach()
endfunction()

if(NOT RBOT_PYTHON_INCLUDE_DIR OR NOT RBOT_NUMPY_INCLUDE_DIR)
  message(FATAL_ERROR "pass -DRBOT_PYTHON_INCLUDE_DIR and -DRBOT_NUMPY_INCLUDE_DIR (tools/build_interfaces.sh does)")
endif()
cmake_language(DEFER DIRECTORY "${CMAKE_SOURCE_DIR}" CALL rbot_fix_wheel_include_dirs)
