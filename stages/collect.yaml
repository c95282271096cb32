# Parameters of `ftd collect` (also read by dvc.yaml). Command-line options override them.
task: walker_walk
episodes: 10
out: data/walker_walk
seed: 0
steps: null          # agent steps per episode; null = the task's full episode
policy: random
split: train         # background clips: train (80) or test (20 held out)
backgrounds: procedural
workers: 2
video: false
