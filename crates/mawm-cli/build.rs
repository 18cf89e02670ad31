fn main() {
    mawm_build::link_libtorch();
    // The bridge embeds the venv's Python: find its libpython without LD_LIBRARY_PATH.
    mawm_build::link_libpython();
}
