name: kuka-kr120
description: >-
  Lab stand-in of the marker-less study: a KUKA KR120 R2700 arm carrying an excavator bucket (A1 swing, A2 boom,
  A3 stick, A5 bucket); link lengths from the KR120 R2700 data sheet, bucket 0.5 m.
boom_m: 1.15
stick_m: 1.22
bucket_m: 0.5
boom_foot: {x_m: 0.35, z_m: 0.675}
limits_deg: {swing: [-185, 185], boom: [-5, 140], stick: [-160, -10], bucket: [-125, 125]}
body: {track_length_m: 1.0, track_width_m: 1.0, track_height_m: 0.3, house_length_m: 0.9, house_width_m: 0.8,
       house_height_m: 0.4, cab_height_m: 0.0, link_width_m: 0.3, bucket_width_m: 0.5}
