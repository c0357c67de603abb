# groundslam-assemble-map: the floor and site maps; OctoMap only in octree.cpp.
find_package(octomap REQUIRED)
add_library(groundslam_assemble-map STATIC assemble_map.cpp scan_pass.cpp voxels.cpp octree.cpp floor_qa.cpp)
target_link_libraries(groundslam_assemble-map PUBLIC groundslam_io PRIVATE ${OCTOMAP_LIBRARIES})
target_include_directories(groundslam_assemble-map SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS})
groundslam_warnings(groundslam_assemble-map)

groundslam_stage(assemble-map SOURCES main.cpp LIBS groundslam_assemble-map)
groundslam_test(assemble-map_test SOURCES assemble_map_test.cpp LIBS groundslam_assemble-map)
groundslam_test(assemble-map_octree_test SOURCES octree_test.cpp LIBS groundslam_assemble-map ${OCTOMAP_LIBRARIES})
if(TARGET assemble-map_octree_test)
  target_include_directories(assemble-map_octree_test SYSTEM PRIVATE ${OCTOMAP_INCLUDE_DIRS})
endif()
