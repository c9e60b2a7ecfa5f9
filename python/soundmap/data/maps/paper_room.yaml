image: paper_room.pgm
resolution: 0.1
origin: [-9.5, -5.75, 0.0]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
