format: nistbench-labels/1
run_id: dsub-014
annotator: truth
domain:
  name: insertion
  version: 1
segments:  # [start_ns, end_ns, state]
- [1767225600000000000, 1767225605300000000, FREE]
- [1767225605300000000, 1767225607100000000, ONSURFACE]
- [1767225607100000000, 1767225641300000000, SEARCHING]
