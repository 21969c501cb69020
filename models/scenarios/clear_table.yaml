description: >-
  Clear the table (Fig. 3.1c): four household objects at random poses on the table, apart from each
  other, to be picked and placed away one by one.
objects:
  - {kind: cylinder}
  - {kind: tape}
  - {kind: mug}
  - {kind: juice_brick}
