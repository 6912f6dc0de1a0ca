# Clean / 0.5 cores / released by frame index: the CPU use the telemetry
# records should step down at frame 100 and back up at frame 200. Written for
# a 500-frame sequence (synthetic:embedded); any selection of more than 200
# frames runs it, 300 or more leaves the released phase 100 frames or more.
name: cpu-step
deadline: true
phases:
  - name: clean
    until_frame: 100
  - name: squeeze
    until_frame: 200
    caps: {cpu: 0.5}
  - name: released
