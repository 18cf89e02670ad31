fn main() {
    mawm_build::link_libtorch();
}
