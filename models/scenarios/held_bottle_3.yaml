description: >-
  Unscrew by one arm (Sec. 3.4.2, Fig. 3.17): bottle 3 upright on the left half of the table reach, held where it
  stands by a fixture (welded to the world) in place of the left hand that holds it in the chapter.
objects:
  - kind: bottle_3
    region: table_left
    held: true
