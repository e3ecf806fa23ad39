# Deployments of the study flows on a process work pool:
#   prefect work-pool create tgm-process --type process
#   prefect deploy --all
#   prefect worker start --pool tgm-process
#   prefect deployment run 'ablation/tgm' --param preset=quick
#   prefect deployment run 'report/tgm' --param experiment=tgm-quick
name: tgm
prefect-version: 3.9.4

build: null
push: null

deployments:
  - name: tgm
    entrypoint: tgm/flows/ablation.py:ablation
    description: "TGM-VLA ablation: demos -> replays -> train every variant -> RLBench/COLOSSEUM evaluation -> tables"
    parameters:
      preset: quick
    work_pool:
      name: tgm-process
      work_queue_name: default
  - name: tgm
    entrypoint: tgm/flows/ablation.py:report
    description: "Regenerate the paper's tables and plots from the MLflow store"
    parameters:
      experiment: tgm-quick
    work_pool:
      name: tgm-process
      work_queue_name: default
