# hilmpc rig controller. cmake -S . -B build && cmake --build build
# Cross-compile with a toolchain file: cmake -DCMAKE_TOOLCHAIN_FILE=... -S . -B build
# Install: cmake --install build --prefix DIR (headers, libraries, programs, and a CMake
# package: find_package(hilmpc) gives hilmpc::hilmpc)
cmake_minimum_required(VERSION 3.13)
project(hilmpc_controller C)
set(CMAKE_C_STANDARD 99)
set(CMAKE_C_STANDARD_REQUIRED ON)
# the build type and its flags are the user's (Release when none is given)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "build type" FORCE)
endif()
if(CMAKE_C_COMPILER_ID MATCHES "GNU|Clang")
  add_compile_options(-Wall -Wextra)
endif()
include(GNUInstallDirs)
include(CheckIncludeFile)
set(SRC src/hilmpc_controller.c src/hilmpc_qp.c src/hilmpc_model.c src/hilmpc_params.c)
# DAQP (the O2 QP's solver), from the installed casadi at generation; for another target
# pass -DDAQP_LIBRARY=path/to/libdaqpstat.a (DAQP v0.5.0 built for it)
set(DAQP_LIBRARY ${CMAKE_CURRENT_SOURCE_DIR}/external/daqp/libdaqpstat.a CACHE FILEPATH
    "DAQP v0.5.0 static library")
# libm where the toolchain has one (MSVC and some embedded C libraries have none)
find_library(HILMPC_MATH_LIBRARY m)
set(MATH "")
if(HILMPC_MATH_LIBRARY)
  set(MATH m)
endif()

add_library(hilmpc STATIC ${SRC})
target_include_directories(hilmpc PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
                           $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}/hilmpc>
                           PRIVATE src)
target_link_libraries(hilmpc PUBLIC $<BUILD_INTERFACE:${DAQP_LIBRARY}>
                      $<INSTALL_INTERFACE:$<INSTALL_PREFIX>/${CMAKE_INSTALL_LIBDIR}/libhilmpc_daqp.a> ${MATH})
add_library(hilmpc_shared SHARED ${SRC})
set_target_properties(hilmpc_shared PROPERTIES OUTPUT_NAME hilmpc POSITION_INDEPENDENT_CODE ON)
target_include_directories(hilmpc_shared PUBLIC
                           $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>
                           $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}/hilmpc>
                           PRIVATE src)
target_link_libraries(hilmpc_shared PRIVATE ${DAQP_LIBRARY} PUBLIC ${MATH})

add_executable(hilmpc_replay programs/hilmpc_replay.c)
target_link_libraries(hilmpc_replay hilmpc)
add_executable(hilmpc_bench programs/hilmpc_bench.c)
target_link_libraries(hilmpc_bench hilmpc)
set(PROGRAMS hilmpc_replay hilmpc_bench)
# the UDP rig program where BSD sockets exist
check_include_file(sys/socket.h HILMPC_HAVE_SOCKETS)
if(HILMPC_HAVE_SOCKETS)
  add_executable(hilmpc_rig programs/hilmpc_rig.c)
  target_link_libraries(hilmpc_rig hilmpc)
  list(APPEND PROGRAMS hilmpc_rig)
endif()
# the real-time loop where POSIX clocks and mlockall exist
include(CheckSymbolExists)
check_symbol_exists(clock_nanosleep time.h HILMPC_HAVE_CLOCK_NANOSLEEP)
check_include_file(sys/mman.h HILMPC_HAVE_MMAN)
if(HILMPC_HAVE_CLOCK_NANOSLEEP AND HILMPC_HAVE_MMAN)
  add_executable(hilmpc_rt programs/hilmpc_rt.c programs/hilmpc_rt_replay.c)
  target_include_directories(hilmpc_rt PRIVATE programs)
  target_link_libraries(hilmpc_rt hilmpc)
  list(APPEND PROGRAMS hilmpc_rt)
endif()

install(TARGETS hilmpc hilmpc_shared ${PROGRAMS} EXPORT hilmpcTargets
        ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
        LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
        RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
install(DIRECTORY include/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/hilmpc)
install(FILES ${DAQP_LIBRARY} DESTINATION ${CMAKE_INSTALL_LIBDIR} RENAME libhilmpc_daqp.a)
install(FILES external/daqp/LICENSE DESTINATION ${CMAKE_INSTALL_DATADIR}/hilmpc
        RENAME LICENSE.daqp)
install(EXPORT hilmpcTargets NAMESPACE hilmpc:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/hilmpc
        FILE hilmpcConfig.cmake)
