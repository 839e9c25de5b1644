//! Training data: meshes → canonical point clouds and rendered views, cached on disk.
