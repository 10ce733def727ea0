# misalignment: per-camera translation U(-1, 1)^3 m
name: trans100
misalign: {trans: 1.0, rot: 0.0, space: metric}   # trans: metres (U(-a,a)^3), rot: degrees (U(-b,b)^3)
beams: {keep: null, sensor: "${oc.select:data.lidar_sensor,hdl32e_elevation}"}    # keep: 16 | 4 | 1 (null = all beams)
points: {keep: null}                             # fraction of points kept per sweep, in (0, 1]
# what the reports show (Markdown column, LaTeX column, figure tick) and where the column goes
label: '100 cm'
tex: '100\,cm'
tick: '100cm'
family: misalignment
severity: 2  # position on the family's axis
clean_tick: 'None'  # the clean column's tick on that axis
family_title: 'Camera-LiDAR misalignment'  # the family's figure panel title
family_tex: 'Misalignment'  # its LaTeX column group
family_order: 1  # column group order (lower first; families without one come last)
