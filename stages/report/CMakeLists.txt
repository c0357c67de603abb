# groundslam-report: the HTML QA page of a work dir.
add_library(groundslam_report STATIC svg.cpp html.cpp load.cpp sections.cpp map_sections.cpp report.cpp verdict.cpp
            floors.cpp)
target_link_libraries(groundslam_report PUBLIC groundslam_io)
groundslam_warnings(groundslam_report)

groundslam_stage(report SOURCES main.cpp LIBS groundslam_report CLI11::CLI11)

# The browser test decodes Chromium's screenshot with zlib when it is there.
groundslam_test(report_test SOURCES report_test.cpp LIBS groundslam_report)
find_package(ZLIB QUIET)
if(ZLIB_FOUND AND TARGET report_test)
  target_link_libraries(report_test PRIVATE ZLIB::ZLIB)
  target_compile_definitions(report_test PRIVATE GS_HAVE_ZLIB)
endif()
