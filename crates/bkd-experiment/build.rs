//! Links libtorch into this crate's binaries and tests (rpath, CUDA); see build/torch_link.rs.
include!("../../build/torch_link.rs");
