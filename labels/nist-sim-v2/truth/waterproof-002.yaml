format: nistbench-labels/1
run_id: waterproof-002
annotator: truth
domain:
  name: insertion
  version: 1
segments:  # [start_ns, end_ns, state]
- [1767225600000000000, 1767225605600000000, FREE]
- [1767225605600000000, 1767225607200000000, ONSURFACE]
- [1767225607200000000, 1767225642700000000, SEARCHING]
