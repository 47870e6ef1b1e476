# The capture agent: job publishing from capture folders
# (import, hot-folder watch) and the facture-capture binary.
add_library(fct_agent STATIC src/agent.c)
target_include_directories(fct_agent PUBLIC include)
target_link_libraries(fct_agent PUBLIC fct_worker fct_common)
add_executable(facture-capture capture_main.c)
target_link_libraries(facture-capture PRIVATE fct_agent)
