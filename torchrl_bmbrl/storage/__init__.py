"""Run-dir storage: the durable transition log, buffer snapshots, result CSVs, atomic writes,
the run-dir lock and the metrics loggers. Files read from a run dir are data, never code."""

from torchrl_bmbrl._exports import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(
    __name__,
    {
        "transition_log": ["CorruptLogError", "TransitionLog"],
        "repair": ["Finding", "check_run_dir", "repair_run_dir"],
        "buffers": ["load_buffer", "new_buffer", "save_buffer"],
        "snapshot": ["UnsafeSnapshotError", "read_snapshot", "write_snapshot"],
        "run_lock": ["RunDirLockedError", "locked_run_dir"],
        "results": ["format_table", "read_rows", "summarize"],
    },
)
