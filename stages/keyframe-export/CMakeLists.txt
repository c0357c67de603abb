# groundslam-keyframe-export: key-frames and local maps by replaying the odometry's sliding map.
add_library(groundslam_keyframe_export STATIC keyframe_export.cpp replay_settings.cpp replay.cpp)
target_link_libraries(groundslam_keyframe_export PUBLIC groundslam_io)
groundslam_warnings(groundslam_keyframe_export)

groundslam_stage(keyframe-export SOURCES main.cpp LIBS groundslam_keyframe_export)
# The test also runs ground-fit's reader on the output when that stage is in the build.
groundslam_test(keyframe-export_test SOURCES keyframe_export_test.cpp
                LIBS groundslam_keyframe_export $<TARGET_NAME_IF_EXISTS:groundslam_ground-fit>)
if(TARGET keyframe-export_test)
  target_compile_definitions(keyframe-export_test PRIVATE
    $<$<TARGET_EXISTS:groundslam_ground-fit>:GS_HAVE_GROUND_FIT=1>)
endif()
