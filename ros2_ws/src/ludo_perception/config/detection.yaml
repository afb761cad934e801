# detection node defaults, generated from ludo_perception.detection_core.DETECTION_PARAMS
# (edit that, then run `python tests/test_node_params.py --write`). Override with
# --ros-args -p NAME:=VALUE or another --params-file; every node also takes `executor`
# (single | events).
detection:
  ros__parameters:
    # checkpoint ('': ARTIFACTS/detector/split<k>/detector.pt)
    detector: ''
    # where the default checkpoint lives
    artifacts: 'artifacts'
    # the split of the default checkpoint
    split: 1
    # lowest detection score published
    score_threshold: 0.3
    # most boxes per frame
    max_dets: 100
    # full frame's horizontal field of view (the synthetic world's) (in [1, 179))
    hfov_deg: 84.0
    # target_enu: not set here: ground point [x, y] in ludo_map of the target to acquire; unset
    #   or []: the detection nearest the image centre (the camera aims there)
    # a detection this near the predicted box's centre matches (>= 0)
    gate_px: 2.5
    # so does one overlapping it this much (the nearest wins) (in [0, 1])
    min_iou: 0.5
    # also publish the target's box in the patch on /ludo/target/box (pairs each frame with
    #   /ludo/camera/slice_info: `ludo run --boxes detector`)
    slice_boxes: false
    # with slice_boxes: wait (up to 5 s) for this many readers of the patch box before
    #   publishing one (ludo run: perception, policy + listeners), so none misses one (>= 0)
    min_box_subscribers: 0
    # side of the box drawn where the target should be while no detection is there (> 0)
    prior_size_m: 4.5
    # torch threads (>= 1)
    threads: 1
    # refuse frames of another width (0 = any size)
    expected_width: 0
    # refuse frames of another height (0 = any size)
    expected_height: 0
