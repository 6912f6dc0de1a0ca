# actionlint's configuration for docs/ci/github-workflow.yml: the self-hosted runner's own label
# (copy it to .github/actionlint.yaml beside the workflow)
self-hosted-runner:
  labels:
    - slamsqueeze
