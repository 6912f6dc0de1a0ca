# A co-tenant that comes, is frozen, and comes back: the dense-optical-flow
# co-tenant reads the same frames as the SLAM system from 25 % to 50 % of the
# selection; on_exit: pause freezes it (cgroup freezer: it keeps its memory
# but takes no CPU) while the next phase omits it, and the last phase lists it
# again with the same settings, so it is resumed rather than restarted.
name: cotenant-pause
phases:
  - name: alone
    until_frame: 25%
  - name: shared
    until_frame: 50%
    workloads:
      - {kind: cotenant, model: flow}
    on_exit: pause
  - name: frozen
    until_frame: 75%
  - name: resumed
    workloads:
      - {kind: cotenant, model: flow}
