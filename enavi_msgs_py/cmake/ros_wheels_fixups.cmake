# Fix-ups that let an ament_cmake interface package build against the ROS 2 Jazzy wheels from
# PyPI. On a normal ROS install (apt, colcon) each of them matches nothing and changes nothing.

# The wheels' exported CMake targets name the include directories of the interpreter the wheels
# were built with (/opt/python/cp3XX-cp3XX/include/python3.XX and its numpy), which do not exist
# here. Point every imported target that names such a missing directory at this interpreter's
# Python and numpy headers. Call it after rosidl_generate_interfaces(), which imports the targets.
function(enavi_fix_ros_wheel_include_dirs)
  get_directory_property(_imported_targets IMPORTED_TARGETS)
  set(_python_found FALSE)
  foreach(_target IN LISTS _imported_targets)
    get_target_property(_include_dirs ${_target} INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT _include_dirs)
      continue()
    endif()
    set(_fixed_dirs "")
    set(_changed FALSE)
    foreach(_dir IN LISTS _include_dirs)
      if(EXISTS "${_dir}" OR NOT _dir MATCHES "/include/python3|numpy")
        list(APPEND _fixed_dirs "${_dir}")
        continue()
      endif()
      if(NOT _python_found)
        find_package(Python3 REQUIRED COMPONENTS Interpreter Development.Module NumPy)
        set(_python_found TRUE)
      endif()
      if(_dir MATCHES "numpy")
        list(APPEND _fixed_dirs ${Python3_NumPy_INCLUDE_DIRS})
      else()
        list(APPEND _fixed_dirs ${Python3_INCLUDE_DIRS})
      endif()
      set(_changed TRUE)
    endforeach()
    if(_changed)
      list(REMOVE_DUPLICATES _fixed_dirs)
      set_target_properties(${_target} PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_fixed_dirs}")
      message(STATUS "ros-wheels fix-up: include dirs of ${_target} -> this interpreter")
    endif()
  endforeach()
endfunction()

# Under pip's isolated build AMENT_PREFIX_PATH names a temporary prefix; ament_package() must not
# record it in the installed package. colcon's own AMENT_PREFIX_PATH is never recorded either,
# so clearing it for the rest of this configure run is harmless there.
macro(enavi_forget_build_prefix)
  if(DEFINED ENV{ENAVI_PIP_BUILD})
    unset(ENV{AMENT_PREFIX_PATH})
  endif()
endmacro()
