// The fused kernels' autograd glue as one translation unit (see build.rs): every glue file
// includes the libtorch headers, so compiled one by one they took 4 × ~12.7 s; together, 18 s.
// Each kernel's glue is still its own file; its loops are in *_kernels.cpp, compiled
// separately with AVX2 + FMA.

#include "glue.h"

#include "cbam_gate.cpp"
#include "channel_norm_silu.cpp"
#include "deconv_out.cpp"
#include "deconv_mid.cpp"
#include "conv_in.cpp"
#include "conv_s2.cpp"
#include "video_loss.cpp"
#include "focal_loss.cpp"
#include "inference_mode.cpp"
#include "two_cores.cpp"

extern "C" void mawm_free_error(char* e) { free(e); }
