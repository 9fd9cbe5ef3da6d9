# Dask settings for datafactory workers.
#
# `datafactory run` applies these in code for the LocalCluster it starts. Workers
# started by hand (`dask worker ...`) read them when pointed at this file:
#
#   DASK_CONFIG=$(python -c "import datafactory.executor as e; print(e.DASK_YAML)") \
#     dask worker --nthreads 1 tcp://HOST:8786
distributed:
  nanny:
    pre-spawn-environ:
      # The nanny sets MALLOC_TRIM_THRESHOLD_=65536 in every worker process; with
      # numpy-heavy rendering that made a shard about 2.4x slower in a probe here.
      # null removes the variable: glibc's default (dynamic) threshold applies.
      MALLOC_TRIM_THRESHOLD_: null
