# Defaults of the detection node (ludo_perception.detection_node).
detection:
  ros__parameters:
    detector: ''                  # '' = <artifacts>/detector/split<k>/detector.pt
    artifacts: artifacts
    split: 1
    score_threshold: 0.3          # lowest detection score published
    max_dets: 100                 # most boxes per frame
    hfov_deg: 84.0                # full frame's horizontal field of view (the synthetic world's)
    min_iou: 0.1                  # overlap with the predicted box that makes a match
    gate_px: 8.0                  # else the nearest detection within this many px
    threads: 1
    expected_width: 0             # 0 = any size
    expected_height: 0
