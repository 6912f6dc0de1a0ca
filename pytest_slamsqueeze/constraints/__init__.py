"""What squeezes a run: caps (CPU, memory, disk, GPU) on cgroups v1/v2 and HAMi-core, the page cache,
competing workloads, and scenarios that change them by phase.

- ``caps/``: the cgroup caps (cpu, memory, disk), each applied and read back; a phase's ``CapSet``; cpusets
- ``cgroups/``: one interface over cgroup v1 and v2 (file layer, groups, version detection, sessions)
- ``gpu/``: GPU caps through HAMi-core, or PyTorch's memory fraction where it is absent
- ``pagecache``: evicting a dataset from the page cache so a disk read cap meets real reads
- ``workloads/``: stress-ng, SqueezeGPU and co-tenants, with the one workload schema
- ``scenario`` (model and API), ``scenario_schema`` (pydantic rules and messages), ``scenario_yaml``

Which cap kinds exist is the registry's (``core.capkinds``). Imports core and datasets only.
"""
