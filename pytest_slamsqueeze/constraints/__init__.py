"""What squeezes a run: caps (CPU, memory, disk, GPU) on cgroups v1/v2 and HAMi-core, the page cache,
competing workloads, and scenarios that change them by phase.

Imports core and datasets only.
"""
