"""Everything in core/ that touches the disk: the file formats and their reading and writing.

- `core.io.mcap`: session recordings (MCAP, one file or several parts): finding the parts, reading
  them as one recording (the recorder actor writes them);
- `core.io.mcap_recover`: a complete, indexed MCAP rebuilt from a truncated one (`hasten recover`);
- `core.io.lerobot`: ACT training data as a LeRobot v3.0 dataset, and back;
- `core.io.datasets`: hasten's own dataset folder (data.npz, stats.json, info.json);
- `core.io.checkpoints`: ACT checkpoints and trained policies (torch files), the training summary;
- `core.io.config_files`: reading a supervisor config's TOML file, and whether the files it names exist.

The rest of core/ is pure computation: it reads and writes no files (tests/test_layering.py checks).
"""
