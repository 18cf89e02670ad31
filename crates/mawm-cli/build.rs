fn main() {
    mawm_build::link_libtorch();
    // The bridge embeds the venv's Python: find its libpython without LD_LIBRARY_PATH.
    if std::env::var_os("CARGO_FEATURE_PYTHON").is_some() {
        mawm_build::link_libpython();
    }
}
