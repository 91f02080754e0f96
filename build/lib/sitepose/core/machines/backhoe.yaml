name: backhoe
description: >-
  Backhoe loader rear arm, as in the marker study (Lundeen et al. 2016); the boom's marker line sits 10.56 deg
  below its pin-to-pin line (kinematic equivalency offset).
boom_m: 2.6
stick_m: 1.9
bucket_m: 0.85
boom_foot: {x_m: 0.0, z_m: 1.1}
marker_offsets_deg: {boom: 10.56, stick: 0.0, bucket: 0.0}
limits_deg: {swing: [-90, 90], boom: [-50, 70], stick: [-165, -20], bucket: [-175, 40]}
body: {track_length_m: 5.8, track_width_m: 2.3, track_height_m: 1.0, house_length_m: 2.4, house_width_m: 2.2,
       house_height_m: 1.2, cab_height_m: 1.6, link_width_m: 0.35, bucket_width_m: 0.6}
