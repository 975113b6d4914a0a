"""Fleet re-simulation: a log archive replayed through two controller set-ups, and what differs.

``powerctl resim`` (:mod:`sim_harness.resim.command`). One log is one job
(:func:`sim_harness.resim.job.run_log`): the replay engine steps each set-up's controller by log
time, every frame it sends is captured and decoded into the published signals, and the two sets of
signals are compared tick by tick. Jobs run in process or on Dask (:mod:`sim_harness.resim.engine`);
results are cached under the output folder by the hashes of the log, both set-ups and the
controller (:mod:`sim_harness.resim.identity`).
"""
