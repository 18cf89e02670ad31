//! Links libtorch: an rpath to its libraries and, where the wheel has them, the CUDA ones.

fn main() {
    mawm_build::link_libtorch();
}
