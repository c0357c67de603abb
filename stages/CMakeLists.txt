# One folder per executable; each adds its library, its main and its tests.
# GROUNDSLAM_ONLY_STAGES (cache, empty: every stage) builds a subset; the
# full list is not cached, so a build folder configured before a stage was
# added still builds it.
set(GROUNDSLAM_ALL_STAGES import info simulate deskew evaluate odometry keyframe-export ground-fit associate
    optimize loop-close calibrate assemble-map report)
set(GROUNDSLAM_ONLY_STAGES "" CACHE STRING "Stage folders to build (empty: all)")
set(stages ${GROUNDSLAM_ALL_STAGES})
if(GROUNDSLAM_ONLY_STAGES)
  set(stages ${GROUNDSLAM_ONLY_STAGES})
endif()
foreach(stage ${stages})
  if(EXISTS ${CMAKE_CURRENT_SOURCE_DIR}/${stage}/CMakeLists.txt)
    add_subdirectory(${stage})
  endif()
endforeach()
