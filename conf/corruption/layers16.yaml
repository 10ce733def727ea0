# LiDAR beam removal 32 -> 16 (beams 1, 3, ..., 31 from the top)
name: layers16
misalign: {trans: 0.0, rot: 0.0, space: metric}   # trans: metres (U(-a,a)^3), rot: degrees (U(-b,b)^3)
beams: {keep: 16, sensor: "${oc.select:data.lidar_sensor,hdl32e_elevation}"}    # keep: 16 | 4 | 1 (null = all beams)
points: {keep: null}                             # fraction of points kept per sweep, in (0, 1]
# what the reports show (Markdown column, LaTeX column, figure tick) and where the column goes
label: '16 layers'
tex: '16'
tick: '16'
family: beams
severity: 1  # position on the family's axis
clean_tick: '32'  # the clean column's tick on that axis
family_title: 'LiDAR layer removal'  # the family's figure panel title
family_tex: 'LiDAR layers'  # its LaTeX column group
family_order: 2  # column group order (lower first; families without one come last)
