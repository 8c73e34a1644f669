"""Files written whole (a temporary name, fsync, rename; staging folders renamed into place) and disparity
files (KITTI PNG16, PFM): what recsm-run, the fleet and recsm-export share. numpy + OpenCV only, no torch."""
