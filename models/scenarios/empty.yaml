description: The cell with nothing on the table.
objects: []
