# The Table 2 sweep: `python -m experiments.table2` (`make table2`).
# One job per (MF type, MFs per input); each job runs k-fold cross-validation on the signals of
# ONE cached reconstruction (prepared once before the jobs start); a callback gathers the jobs'
# results into table2.md / table2.csv in the sweep directory when the multirun ends.
# A rerun skips jobs whose result (for the same config) already exists.
defaults:
  - table2_schema
  - _self_
  - dataset: synth
  - vo: opencv
  - signals: jetta
  - anfis: default
  - trainer: hybrid
  - fusion: paper
  - cv: tenfold
  - sweep: paper
  - paths: default
  - experiment: null
  - override hydra/launcher: local

skip_finished: true

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      # the lists of the `sweep` group, as Hydra sweeps ("trimf,trapmf,..."). The jobs start in
      # this order (MF count outer, largest first): a job's cost grows with its rule count
      # (n_mfs ** 3), so the costliest start first and the workers finish together
      # (longest-processing-time first). The job folders and the table do not depend on it.
      anfis.n_mfs: sort(${sweep_values:${sweep.n_mfs}},reverse=true)
      anfis.mf_type: ${sweep_values:${sweep.mf_types}}
  sweep:
    # Fixed (not time-stamped) so that a rerun finds and skips finished jobs.
    dir: outputs/table2/${dataset.name}
    subdir: ${anfis.mf_type}_${anfis.n_mfs}
  callbacks:
    table2:
      _target_: experiments.table2.Table2Callback
