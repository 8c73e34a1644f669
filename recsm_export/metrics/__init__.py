"""How a disparity and its confidence are scored, numpy only: `stereo.py` (EPE, KITTI D1, bad-N, density, TEPE)
and `sparsification.py` (sparsification curves, AUSE, calibration). recsm-run's --gt, recsm-eval and the
precision gate all score with these."""
