# Deployments of the study flows on a process work pool:
#   prefect work-pool create tgm-process --type process
#   prefect deploy --all
#   prefect worker start --pool tgm-process
#   prefect deployment run 'ablation/tgm' --params '{"spec": {"preset": "quick"}}'   (a tgm_flows.spec.StudySpec)
#   prefect deployment run 'report/tgm' --param experiment=tgm-quick
name: tgm
prefect-version: 3.9.4

build: null
push: null

# The entrypoints are module paths of the installed package (tgm_flows.ablation.<flow>), so a worker started in
# any folder, on any machine where tgm is installed, loads the flows: there is no code to pull. (A templated
# set_working_directory such as "{{ $PWD }}" would be resolved at run time in the worker's environment, and
# Prefect's default pull step is the absolute folder `prefect deploy` ran in.) State goes where tgm puts it
# (TGM_HOME, the checkout's .tgm/, or the user data folder); set TGM_HOME or MLFLOW_TRACKING_URI in job_variables.
pull: []

deployments:
  - name: tgm
    entrypoint: tgm_flows.ablation.ablation
    description: "TGM-VLA ablation: demos -> replays -> train every variant -> RLBench/COLOSSEUM evaluation -> tables"
    parameters:
      spec: {preset: quick}   # a StudySpec (tgm_flows.spec): the fields of `tgm ablate`'s options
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
    entrypoint: tgm_flows.ablation.report
    description: "Regenerate the paper's tables and plots from the MLflow store"
    parameters:
      experiment: tgm-quick
    work_pool:
      name: tgm-process
      work_queue_name: default
      job_variables:
        env:
          PYTHONUNBUFFERED: "1"
