# One line per module: fct_unit_test(<module> <libraries>).
fct_unit_test(err fct_common)
fct_unit_test(alloc fct_common)
fct_unit_test(color fct_common)
fct_unit_test(fs fct_common)
fct_unit_test(pool fct_common)
fct_unit_test(curve fct_common)
