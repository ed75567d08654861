# The default symbolic domain of a peg or connector insertion (nistbench's own design; the paper's figure is not
# public). Every state gives each predicate a value: true, false, or null (unspecified: the state does not
# determine it, and the predicate's classifier is not trained on frames of that state).
name: insertion
version: 1
description: Peg-in-hole and connector insertion on the NIST Assembly Task Board 1.

predicates:
  motion-force-in-contact:
    kind: motion-force
    description: The part touches the board (force beyond the free-space noise floor).
  motion-force-axis-aligned:
    kind: motion-force
    description: The part's tip is inside the hole's opening (lateral motion blocked, force along the axis).
  motion-force-dropping:
    kind: motion-force
    description: The part is moving down into the hole, not resting on a surface.
  motion-force-fully-inserted:
    kind: motion-force
    description: The part is at the hole's bottom (blocked downward, no further motion).
  visual-above:
    kind: visual
    description: The part's tip is above the mount's top surface.
  visual-below:
    kind: visual
    description: The part's tip is below the mount's top surface (in the hole, or past the mount's edge).
  visual-inserted:
    kind: visual
    description: The part is in the hole, deeper than the chamfer.
  visual-fully-inserted:
    kind: visual
    description: The part is in the hole at full insertion depth.
  visual-fallen:
    kind: visual
    description: The part is off the mount (fell past its edge) or out of the gripper.

actions:
  Prepare:
    description: Move above the hole.
  MakeContact:
    description: Move down until the contact force threshold.
  Search:
    description: Lissajous pattern in x-y while pressing down.
  Insert:
    description: Push down into the hole.

initial: [FREE]

states:
  FREE:
    description: In free space above the board.
    color: "#9e9e9e"
    actions: [Prepare, MakeContact, Search]
    next: [ONSURFACE, ALIGNED, FALLEN]  # ALIGNED: the part lands right in the hole's opening
    predicates:
      motion-force-in-contact: false
      motion-force-axis-aligned: false
      motion-force-dropping: false
      motion-force-fully-inserted: false
      visual-above: true
      visual-below: false
      visual-inserted: false
      visual-fully-inserted: false
      visual-fallen: false
  ONSURFACE:
    description: Resting on the mount's surface before the search starts.
    color: "#42a5f5"
    actions: [MakeContact, Search]
    next: [SEARCHING, ALIGNED, FREE, FALLEN]
    predicates: &on-surface
      motion-force-in-contact: true
      motion-force-axis-aligned: false
      motion-force-dropping: false
      motion-force-fully-inserted: false
      visual-above: true
      visual-below: false
      visual-inserted: false
      visual-fully-inserted: false
      visual-fallen: false
  SEARCHING:
    description: Sliding over the mount's surface in the search pattern.
    color: "#ffa726"
    actions: [Search, Insert]
    next: [ALIGNED, FALLEN, FREE]
    predicates: *on-surface
  ALIGNED:
    description: The tip has dropped slightly into the hole's opening.
    color: "#ab47bc"
    actions: [MakeContact, Search, Insert]
    next: [INSERTED, SEARCHING, ONSURFACE, FALLEN]  # ONSURFACE: out of the opening again before the search
    predicates:
      motion-force-in-contact: true
      motion-force-axis-aligned: true
      motion-force-dropping: true
      motion-force-fully-inserted: false
      visual-above: null
      visual-below: null
      visual-inserted: false
      visual-fully-inserted: false
      visual-fallen: false
  INSERTED:
    description: In the hole, not at full depth.
    color: "#66bb6a"
    actions: [MakeContact, Search, Insert]
    next: [FULLYINSERTED, ALIGNED]
    predicates:
      motion-force-in-contact: true
      motion-force-axis-aligned: true
      motion-force-dropping: null
      motion-force-fully-inserted: false
      visual-above: false
      visual-below: true
      visual-inserted: true
      visual-fully-inserted: false
      visual-fallen: false
  FULLYINSERTED:
    description: At the hole's bottom.
    color: "#1b5e20"
    actions: [MakeContact, Search, Insert]
    next: [INSERTED]
    predicates:
      motion-force-in-contact: true
      motion-force-axis-aligned: true
      motion-force-dropping: false
      motion-force-fully-inserted: true
      visual-above: false
      visual-below: true
      visual-inserted: true
      visual-fully-inserted: true
      visual-fallen: false
  FALLEN:
    description: Off the mount past its edge, or dropped from the gripper.
    color: "#e53935"
    actions: [Prepare, MakeContact, Search, Insert]
    next: [FREE]
    predicates:
      motion-force-in-contact: null
      motion-force-axis-aligned: false
      motion-force-dropping: null
      motion-force-fully-inserted: false
      visual-above: false
      visual-below: true
      visual-inserted: false
      visual-fully-inserted: false
      visual-fallen: true
