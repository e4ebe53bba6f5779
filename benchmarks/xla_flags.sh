# XLA_FLAGS settings the GPU scripts compare (sourced, not run):
#   CB      CUDA-graph command buffers for whole update loops and, where XLA can, while loops
#   STREAM  honour JAX's compute_on("gpu_stream:N") annotations (SACConfig.overlap_updates)
CB="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,CONDITIONAL,WHILE"
STREAM="--xla_gpu_experimental_stream_annotation=true"
