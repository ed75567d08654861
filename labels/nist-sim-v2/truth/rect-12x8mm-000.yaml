format: nistbench-labels/1
run_id: rect-12x8mm-000
annotator: truth
domain:
  name: insertion
  version: 1
segments:  # [start_ns, end_ns, state]
- [1767225600000000000, 1767225605800000000, FREE]
- [1767225605800000000, 1767225607700000000, ONSURFACE]
- [1767225607700000000, 1767225643200000000, SEARCHING]
