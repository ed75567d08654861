format: nistbench-labels/1
run_id: rect-8x7mm-006
annotator: sim-annotator
domain:
  name: insertion
  version: 1
segments:  # [start_ns, end_ns, state]
- [1767225600000000000, 1767225606400000000, FREE]
- [1767225606400000000, 1767225608100000000, ONSURFACE]
- [1767225608100000000, 1767225642600000000, SEARCHING]
