"""ResNet18 target classifier (train/eval/infer), scene purification, per-view caches, passive
recognition benchmark, perception node."""
