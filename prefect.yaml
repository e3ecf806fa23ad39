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

# A worker started in any folder first changes to the repository this file was deployed from ($PWD when
# `prefect deploy` ran), so the entrypoints and the project's embedded defaults (<repo>/.tgm) resolve there.
pull:
  - prefect.deployments.steps.set_working_directory:
      directory: "{{ $PWD }}"

deployments:
  - name: tgm
    entrypoint: tgm/flows/ablation.py:ablation
    description: "TGM-VLA ablation: demos -> replays -> train every variant -> RLBench/COLOSSEUM evaluation -> tables"
    parameters:
      preset: quick
    work_pool:
      name: tgm-process
      work_queue_name: default
      # the flow run's environment: unbuffered logs; add MLFLOW_TRACKING_URI (a shared server) or TGM_HOME (where
      # the stage folders and the default SQLite store live) here; without them the worker's own environment
      # and <repo>/.tgm apply
      job_variables:
        env:
          PYTHONUNBUFFERED: "1"
  - name: tgm
    entrypoint: tgm/flows/ablation.py:report
    description: "Regenerate the paper's tables and plots from the MLflow store"
    parameters:
      experiment: tgm-quick
    work_pool:
      name: tgm-process
      work_queue_name: default
      job_variables:
        env:
          PYTHONUNBUFFERED: "1"
