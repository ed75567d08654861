format: nistbench-labels/1
run_id: round-16mm-008
annotator: sim-annotator
domain:
  name: insertion
  version: 1
segments:  # [start_ns, end_ns, state]
- [1767225600000000000, 1767225605000000000, FREE]
- [1767225605000000000, 1767225606500000000, ONSURFACE]
- [1767225606500000000, 1767225640300000000, SEARCHING]
