//! Links libtorch (rpath, CUDA) and compiles the fused CPU kernels in `csrc/` against the
//! libtorch headers that torch-sys found (it reports its lib directory as
//! `DEP_TCH_LIBTORCH_LIB`; the headers sit next to it). Objects compiled from the same inputs
//! before are reused (`build/kernel_cache.rs`).

use std::path::PathBuf;

#[path = "build/kernel_cache.rs"]
mod kernel_cache;

/// Every file in `csrc/`: the sources of both libraries and the headers they include.
const CSRC: [&str; 20] = [
    "glue.h",
    "kernels_glue.cpp",
    "channel_norm_silu.cpp",
    "channel_norm_silu_kernels.cpp",
    "cbam_gate.cpp",
    "cbam_gate_kernels.cpp",
    "deconv_out.cpp",
    "conv_in.cpp",
    "conv_s2.cpp",
    "conv_s2_kernels.cpp",
    "deconv_out_kernels.cpp",
    "deconv_mid.cpp",
    "deconv_mid_kernels.cpp",
    "video_loss.cpp",
    "video_loss_kernels.cpp",
    "focal_loss.cpp",
    "focal_loss_kernels.cpp",
    "inference_mode.cpp",
    "two_cores.cpp",
    "cephes_exp.h",
];

fn main() {
    mawm_build::link_libtorch();
    for f in CSRC {
        println!("cargo:rerun-if-changed=csrc/{f}");
    }
    println!("cargo:rerun-if-changed=build/kernel_cache.rs");
    println!("cargo:rustc-check-cfg=cfg(mawm_kernels)");
    println!("cargo:rerun-if-env-changed=MAWM_REQUIRE_KERNELS");
    // torch-sys reports its libtorch on Linux and macOS; elsewhere the fused kernels are left
    // out and the ATen compositions run (mawm-core falls back to them), unless they are required (`make test`).
    let Some(lib) = std::env::var_os("DEP_TCH_LIBTORCH_LIB").map(PathBuf::from) else {
        if std::env::var_os("MAWM_REQUIRE_KERNELS").is_some() {
            panic!("MAWM_REQUIRE_KERNELS is set, but torch-sys reported no libtorch (DEP_TCH_LIBTORCH_LIB), so the fused CPU kernels cannot be built");
        }
        println!("cargo:warning=libtorch location unknown: building without the fused CPU kernels");
        return;
    };
    println!("cargo:rustc-cfg=mawm_kernels");
    let include = lib
        .parent()
        .map(PathBuf::from)
        .unwrap_or_default()
        .join("include");
    let abi = std::env::var("LIBTORCH_CXX11_ABI").unwrap_or_else(|_| "1".into());
    let sources: Vec<PathBuf> = CSRC.iter().map(|f| PathBuf::from("csrc").join(f)).collect();
    // Which libtorch's headers the glue sees: their folder, version and build configuration.
    let mut headers = include
        .canonicalize()
        .unwrap_or_else(|_| include.clone())
        .into_os_string()
        .into_encoded_bytes();
    for f in ["torch/csrc/api/include/torch/version.h", "ATen/Config.h"] {
        headers.extend(std::fs::read(include.join(f)).unwrap_or_default());
    }

    // The autograd glue: plain flags, like torch-sys's own C++. One translation unit that
    // includes each kernel's glue file, so the libtorch headers (~13 s) compile once. -O1: the
    // glue only checks inputs, allocates and hands blocks to the loops below (its one arithmetic
    // loop, the per-thread sums' ordered double additions, rounds the same at any level), and
    // -O3 took 28 s of compiler time instead of 18 on every build that runs this script.
    let mut glue = cc::Build::new();
    glue.cpp(true)
        .pic(true)
        .warnings(false)
        .include(&include)
        .include(include.join("torch/csrc/api/include"))
        .flag("-std=c++17")
        .flag("-fopenmp")
        .flag(format!("-D_GLIBCXX_USE_CXX11_ABI={abi}"))
        .flag("-DGLOG_USE_GLOG_EXPORT")
        .opt_level(1)
        .file("csrc/kernels_glue.cpp");
    kernel_cache::compile(&glue, "mawm_kernels_glue", &sources, &headers);

    // The loops: AVX2 + FMA intrinsics on x86-64 (called only where the CPU has both).
    let mut k = cc::Build::new();
    k.cpp(true)
        .pic(true)
        .warnings(false)
        .flag("-std=c++17")
        // `#pragma omp simd` (vectorised sums) without the OpenMP runtime.
        .flag("-fopenmp-simd")
        .opt_level(3);
    if std::env::var("CARGO_CFG_TARGET_ARCH").as_deref() == Ok("x86_64") {
        k.flag("-mavx2").flag("-mfma");
    }
    k.file("csrc/channel_norm_silu_kernels.cpp")
        .file("csrc/cbam_gate_kernels.cpp")
        .file("csrc/deconv_out_kernels.cpp")
        .file("csrc/deconv_mid_kernels.cpp")
        .file("csrc/conv_s2_kernels.cpp")
        .file("csrc/video_loss_kernels.cpp")
        .file("csrc/focal_loss_kernels.cpp");
    kernel_cache::compile(&k, "mawm_kernels_simd", &sources, &[]);
}
