# @package _global_
# The paper's fusion result (Sections 4-5, Figs. 10-21): a drive of its size (13,900 frames,
# 9,800 train / 4,100 test), 4 gaussmf per input, 64 rules, linear consequents, hybrid learning,
# with the paper's names for inputs, MFs and output.
#   python -m experiments.pipeline experiment=paper_fusion
# MATLAB's anfis has no regularisation, and neither has this run (trainer.ridge: null).
# Measured on the generated paper-scale drive (test route, MAE vs exact): 4.9 % with the VO of
# session 4 (4.8 % with session 3's; best checking epoch 0: the premise steps never helped, so
# trainer.premise_space changes nothing); with session 2's less accurate VO (vo_sim3 2.86 %
# against 1.66 % now) the unregularised system extrapolated to 22.7 % (ridge=auto + pooled: 5.1 %).
# The main job's v_vo_scaled input gives 2.0 % (the paper reports about 4 % on its own data).
defaults:
  - override /dataset: paper_scale
  - override /anfis: paper
  - override /trainer: hybrid

trainer:
  epochs: 100
  ridge: null  # MATLAB's anfis: plain least squares, no regularisation
  ridge_target: zero
