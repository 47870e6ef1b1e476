1
a nan 0 1
