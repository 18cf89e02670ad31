fn main() {
    mawm_build::link_libtorch();
    mawm_build::link_libpython();
}
