# Defaults of the detection node (ludo_perception.detection_node).
detection:
  ros__parameters:
    detector: ''                  # '' = <artifacts>/detector/split<k>/detector.pt
    artifacts: artifacts
    split: 1
    score_threshold: 0.3          # lowest detection score published
    max_dets: 100                 # most boxes per frame
    hfov_deg: 84.0                # full frame's horizontal field of view (the synthetic world's)
    gate_px: 2.5                  # a detection this near the predicted box's centre matches
    min_iou: 0.5                  # so does one overlapping it this much (the nearest wins)
    threads: 1
    expected_width: 0             # 0 = any size
    expected_height: 0
