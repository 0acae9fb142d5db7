# fmukf's exported estimator: the FMI 2 or FMI 3 Co-Simulation face (cs_fmi<FMI_VERSION>.c)
# over the shared estimator's units and the compiled core's (ENGINE_DIR/sources.cmake), in
# one shared library (built by fmukf.export.build).
cmake_minimum_required(VERSION 3.10)
project(fmukf_estimator C)
find_package(Threads)
include(${ENGINE_DIR}/sources.cmake)
add_library(fmukf_estimator MODULE cs_fmi${FMI_VERSION}.c estimator.c fmu_state.c plant.c
            config.c location.c messages.c ${FMUKF_ENGINE_SOURCES})
set_target_properties(fmukf_estimator PROPERTIES PREFIX "" OUTPUT_NAME "fmukf_estimator${FMI_VERSION}"
                      C_VISIBILITY_PRESET hidden)
target_include_directories(fmukf_estimator PRIVATE ${ENGINE_DIR} ${FMI_HEADERS})
# no fused multiply-adds: the same rounding as the core behind `fmukf run`
target_compile_options(fmukf_estimator PRIVATE -O2 -ffp-contract=off)
target_link_libraries(fmukf_estimator m ${CMAKE_DL_LIBS} ${CMAKE_THREAD_LIBS_INIT})
