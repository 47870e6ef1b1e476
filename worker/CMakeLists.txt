# libfacture-worker: tile-level science (flat-field, normals, albedo,
# specular, normal filtering) and, later, the worker daemon.
