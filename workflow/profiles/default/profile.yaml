# Workflow profile used by ./reproduce.sh (--workflow-profile workflow/profiles/default).
# Cluster settings live in their own profiles beside this one.
rerun-incomplete: true
show-failed-logs: true
printshellcmds: true
default-resources:
  - mem_mb=2000
  - runtime=30
