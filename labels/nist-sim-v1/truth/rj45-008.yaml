format: nistbench-labels/1
run_id: rj45-008
annotator: truth
domain:
  name: insertion
  version: 1
segments:  # [start_ns, end_ns, state]
- [1767225600000000000, 1767225604800000000, FREE]
- [1767225604800000000, 1767225606400000000, ONSURFACE]
- [1767225606400000000, 1767225642300000000, SEARCHING]
