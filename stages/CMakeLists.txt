# One folder per executable; each adds its library, its main and its tests.
set(GROUNDSLAM_STAGES "import;info;simulate;deskew;evaluate;odometry;keyframe-export;ground-fit;associate;optimize;loop-close;calibrate;assemble-map;report"
    CACHE STRING "Stage folders to build (all by default)")
foreach(stage ${GROUNDSLAM_STAGES})
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${stage}/CMakeLists.txt)
    add_subdirectory(${stage})
  endif()
endforeach()
