"""Run-dir storage: the durable transition log, buffer snapshots, result CSVs, atomic writes,
the run-dir lock and the metrics loggers. Files read from a run dir are data, never code."""
