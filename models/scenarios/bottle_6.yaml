description: >-
  Unscrew validation (Sec. 3.4.2, Fig. 3.17): bottle 6 standing upright, alone, on the left half of
  the table reach, where the left hand grasps it from the side and the right hand unscrews its cap.
objects:
  - kind: bottle_6
    region: table_left
