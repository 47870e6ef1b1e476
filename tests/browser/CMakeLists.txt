# Browser tests (label browser): Debian's chromium driven by playwright-core
# from npm (package.json here; ops/test.sh runs `npm install` in this
# folder).  The test skips, saying why, when node, chromium or node_modules
# are absent.
find_program(FCT_NODE node)
if(FCT_NODE)
  fct_add_test(NAME browser.rti_viewer LABELS browser
    COMMAND ${FCT_NODE} ${CMAKE_CURRENT_SOURCE_DIR}/test_viewer.mjs TIMEOUT 120)
else()
  message(STATUS "node not found: the browser tests are not registered")
endif()
