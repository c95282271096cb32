# Parameters of `ftd pretrain-selector` (also read by dvc.yaml). Command-line options override them.
out: data/selector.pt
steps: 1500
backend: felzenszwalb
preset: cpu          # paper: batch 128 + faithful token CNN; cpu: batch 32 + pooled tokens
batch_size: null     # null: the preset's
token_encoder: null  # null: the preset's; faithful | pooled
device: cpu
lr: 0.0003
eta2: 1.0            # weight of L_reward
eta3: 1.0            # weight of L_dynamic
eval_every: 250
seed: 0
