//! Finds the linked libtorch's lib folder (`BKD_LIBTORCH_LIB`) as every
//! torch-linking crate does; see build/torch_link.rs.
include!("../../build/torch_link.rs");
