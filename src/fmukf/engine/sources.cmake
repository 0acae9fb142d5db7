# The compiled core's units: the core's own library (CMakeLists.txt here) and the
# exported estimator (fmukf/export/CMakeLists.txt) compile the same list.
set(FMUKF_ENGINE_DIR ${CMAKE_CURRENT_LIST_DIR})
set(FMUKF_ENGINE_SOURCES
    ${CMAKE_CURRENT_LIST_DIR}/model.c
    ${CMAKE_CURRENT_LIST_DIR}/fmu_calls.c
    ${CMAKE_CURRENT_LIST_DIR}/rk.c
    ${CMAKE_CURRENT_LIST_DIR}/events.c
    ${CMAKE_CURRENT_LIST_DIR}/brent.c
    ${CMAKE_CURRENT_LIST_DIR}/parameters.c
    ${CMAKE_CURRENT_LIST_DIR}/linalg.c
    ${CMAKE_CURRENT_LIST_DIR}/ukf.c
    ${CMAKE_CURRENT_LIST_DIR}/ekf.c
    ${CMAKE_CURRENT_LIST_DIR}/gate.c
    ${CMAKE_CURRENT_LIST_DIR}/run.c
    ${CMAKE_CURRENT_LIST_DIR}/smoother.c
    ${CMAKE_CURRENT_LIST_DIR}/threads.c)
