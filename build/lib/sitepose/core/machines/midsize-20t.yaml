name: midsize-20t
description: Midsize 20 t hydraulic excavator (CAT 320 class), 5.6 m boom, 2.7 m stick.
boom_m: 5.6
stick_m: 2.7
bucket_m: 1.45
boom_foot: {x_m: 0.15, z_m: 1.95}
marker_offsets_deg: {boom: 0.0, stick: 0.0, bucket: 0.0}
limits_deg: {swing: [-180, 180], boom: [-40, 65], stick: [-155, -25], bucket: [-175, 35]}
body: {track_length_m: 4.45, track_width_m: 2.8, track_height_m: 0.92, house_length_m: 3.0, house_width_m: 2.6,
       house_height_m: 1.1, cab_height_m: 1.6, link_width_m: 0.55, bucket_width_m: 1.2}
