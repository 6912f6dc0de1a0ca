# E6, recovery after a transient squeeze (paper, section "Recovery after a
# Transient Squeeze"): nothing applied for the first 30 % of the selected
# frames, a half-core CPU cap for the next 20 %, the cap lifted for the
# remaining 50 %. The ends are shares of the selection, so the squeeze covers
# the same stretch of trajectory in every run of the same sequence.
name: e6-recovery
experiment: E6
deadline: true
phases:
  - name: clean
    until_frame: 30%
  - name: squeeze
    until_frame: 50%
    caps: {cpu: 0.5}
  - name: released
