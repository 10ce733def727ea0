# LiDAR beam removal 32 -> 4 (beams 7, 9, 11, 13 from the top)
name: layers4
misalign: {trans: 0.0, rot: 0.0, space: metric}   # trans: metres (U(-a,a)^3), rot: degrees (U(-b,b)^3)
beams: {keep: 4, sensor: "${oc.select:data.lidar_sensor,hdl32e_elevation}"}    # keep: 16 | 4 | 1 (null = all beams)
points: {keep: null}                             # fraction of points kept per sweep, in (0, 1]
