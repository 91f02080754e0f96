name: small-excavator
description: >-
  A 5 t class compact excavator, the size of the LiDAR workspace study's machines; the body sizes shape the
  scanner simulator's meshes and the estimator's box model.
boom_m: 2.6
stick_m: 1.4
bucket_m: 0.7
boom_foot: {x_m: 0.45, z_m: 1.0}
marker_offsets_deg: {boom: 0.0, stick: 0.0, bucket: 0.0}
limits_deg: {swing: [-180, 180], boom: [-30, 60], stick: [-150, -30], bucket: [-150, 30]}
body: {track_length_m: 2.6, track_width_m: 1.9, track_height_m: 0.5, house_length_m: 2.0, house_width_m: 1.8,
       house_height_m: 0.8, cab_height_m: 1.2, link_width_m: 0.28, bucket_width_m: 0.6}
