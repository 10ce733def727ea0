# misalignment: per-camera roll/pitch/yaw U(-1, 1)^3 degrees
name: rot1
misalign: {trans: 0.0, rot: 1.0, space: metric}   # trans: metres (U(-a,a)^3), rot: degrees (U(-b,b)^3)
beams: {keep: null, sensor: "${oc.select:data.lidar_sensor,hdl32e_elevation}"}    # keep: 16 | 4 | 1 (null = all beams)
points: {keep: null}                             # fraction of points kept per sweep, in (0, 1]
# what the reports show (Markdown column, LaTeX column, figure tick) and where the column goes
label: '1°'
tex: '$1^{\circ}$'
tick: '1°'
family: misalignment
severity: 3  # position on the family's axis
clean_tick: 'None'  # the clean column's tick on that axis
family_title: 'Camera-LiDAR misalignment'  # the family's figure panel title
family_tex: 'Misalignment'  # its LaTeX column group
family_order: 1  # column group order (lower first; families without one come last)
