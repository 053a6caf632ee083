# Small programs built against the C++ OpenIGTLink reference library (Debian: libopenigtlink-dev)
# to check that cathsense's wire format interoperates. Built by tests/interop/conftest.py.
cmake_minimum_required(VERSION 3.13)
project(cathsense_igtl_interop CXX)

find_package(OpenIGTLink REQUIRED PATHS /usr/lib/openigtlink)
include(${OpenIGTLink_USE_FILE})

add_executable(igtl_receiver igtl_receiver.cxx)
target_link_libraries(igtl_receiver ${OpenIGTLink_LIBRARIES})

add_executable(igtl_tracker_server igtl_tracker_server.cxx)
target_link_libraries(igtl_tracker_server ${OpenIGTLink_LIBRARIES})
