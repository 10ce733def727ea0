# clean evaluation: no corruption
name: none
misalign: {trans: 0.0, rot: 0.0, space: metric}   # trans: metres (U(-a,a)^3), rot: degrees (U(-b,b)^3)
beams: {keep: null, sensor: "${oc.select:data.lidar_sensor,hdl32e_elevation}"}    # keep: 16 | 4 | 1 (null = all beams)
points: {keep: null}                             # fraction of points kept per sweep, in (0, 1]
severity: null   # the families' severity (1 | 2 | 3); clean has none, so a suite's severity axis leaves it clean
# what the reports show (Markdown column, LaTeX column, figure tick) and where the column goes
label: 'None'
tex: 'None'
family: clean
family_title: 'Clean'  # the family's figure panel title
family_tex: 'Clean'  # its LaTeX column group
family_order: 0  # column group order (lower first; families without one come last)
