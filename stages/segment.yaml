# Parameters of `ftd segment` (also read by dvc.yaml). Command-line options override them.
backend: felzenszwalb   # felzenszwalb | mobilesam | oracle
workers: 2
checkpoint: null        # mobilesam: path to mobile_sam.pt (or set FTD_MOBILESAM_CHECKPOINT)
device: cpu             # cpu | cuda
batch_size: 8
sam_image_size: 1024    # the paper's setting; 512 or 256 are the speed levers
points_per_side: 8
half: false             # float16, CUDA only
