format: nistbench-labels/1
run_id: waterproof-003
annotator: truth
domain:
  name: insertion
  version: 1
segments:  # [start_ns, end_ns, state]
- [1767225600000000000, 1767225604200000000, FREE]
- [1767225604200000000, 1767225606000000000, ONSURFACE]
- [1767225606000000000, 1767225641900000000, SEARCHING]
