# Config of tests/optuna_toy_app.py (see there).
x: 0.5
y: 0.5
layers: 1
seed: 0
epochs: 3
epoch_s: 0.0
epoch_cpu_s: 1.0
fail_above: null
return_none: false
record_dir: null
# Set by the Optuna sweeper, as in the training app's conf/config.yaml.
trial:
  storage: null
  study_name: null
  number: null
  member: null
