# One folder per executable; each adds its library, its main and its tests.
foreach(stage info simulate evaluate)
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${stage}/CMakeLists.txt)
    add_subdirectory(${stage})
  endif()
endforeach()
