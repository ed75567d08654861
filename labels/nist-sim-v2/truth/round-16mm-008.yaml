format: nistbench-labels/1
run_id: round-16mm-008
annotator: truth
domain:
  name: insertion
  version: 1
segments:  # [start_ns, end_ns, state]
- [1767225600000000000, 1767225604900000000, FREE]
- [1767225604900000000, 1767225606600000000, ONSURFACE]
- [1767225606600000000, 1767225640300000000, SEARCHING]
