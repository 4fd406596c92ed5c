r"""Builds ``collapse.pvsm.template`` from a real femgran output (run with ParaView's pvpython).

Not part of femgran at run time: femgran only fills in the template
(:func:`femgran.io.write_collapse_state`). Rebuild it with, e.g.::

    femgran run set1 --backend fv --set numerics.fv.dx=0.04 --set time.t_end=0.1 --out /tmp/pv-fv
    xvfb-run -a pvpython femgran/templates/build_collapse_pvsm.py /tmp/pv-fv/fields.pvd \\
        femgran/templates/collapse.pvsm.template

The pipeline: the ``fields.pvd`` series coloured by the cell data c over 0..c*, arrows of
u_solid at cell centres, the time in the upper left corner, a 2-D parallel camera on the
channel. The saved state is reduced to what differs from ParaView's defaults (a state loads
onto fresh proxies), and the values that depend on the run become ``${...}`` placeholders.
"""

import sys
import xml.etree.ElementTree as ET

from paraview import servermanager as sm
from paraview.simple import (
    AnnotateTimeFilter,
    CellCenters,
    ColorBy,
    GetActiveViewOrCreate,
    GetAnimationScene,
    GetColorTransferFunction,
    GetOpacityTransferFunction,
    GetScalarBar,
    Glyph,
    Hide,
    PVDReader,
    Render,
    SaveState,
    Show,
)

series, template = sys.argv[1], sys.argv[2]
# matplotlib's viridis at 0, 1/4, 1/2, 3/4, 1 of the range 0..c* (built with c* = 1)
VIRIDIS = [
    (0.267004, 0.004874, 0.329415),
    (0.229739, 0.322361, 0.545706),
    (0.127568, 0.566949, 0.550556),
    (0.369214, 0.788888, 0.382914),
    (0.993248, 0.906157, 0.143936),
]

reader = PVDReader(registrationName="fields.pvd", FileName=series)
view = GetActiveViewOrCreate("RenderView")
view.ViewSize = [1600, 700]
view.OrientationAxesVisibility = 0
view.UseColorPaletteForBackground = 0
view.Background = [1, 1, 1]
disp = Show(reader, view)
disp.Representation = "Surface"
disp.Ambient, disp.Diffuse = 1.0, 0.0  # unlit: the colours are the colour map's
ColorBy(disp, ("CELLS", "c"))
lut = GetColorTransferFunction("c")
lut.AutomaticRescaleRangeMode = "Never"
lut.ColorSpace = "Lab"  # the default, "Diverging", turns white between the viridis points
lut.RGBPoints = [v for i, rgb in enumerate(VIRIDIS) for v in (i / 4, *rgb)]
lut.ScalarRangeInitialized = 1
GetOpacityTransferFunction("c").RescaleTransferFunction(0.0, 1.0)
disp.SetScalarBarVisibility(view, True)
bar = GetScalarBar(lut, view)
bar.Title = "c (solid volume fraction)"
bar.ComponentTitle = ""
bar.Orientation = "Horizontal"
bar.WindowLocation = "Any Location"
bar.Position = [0.3, 0.05]
bar.ScalarBarLength = 0.4
bar.TitleColor = bar.LabelColor = [0, 0, 0]
centres = CellCenters(registrationName="cell centres", Input=reader)
Hide(centres, view)
glyph = Glyph(registrationName="u_solid arrows", Input=centres, GlyphType="Arrow")
glyph.OrientationArray = ["POINTS", "u_solid"]
glyph.ScaleArray = ["POINTS", "u_solid"]
glyph.ScaleFactor = 0.123
glyph.GlyphMode = "Uniform Spatial Distribution (Bounds Based)"
glyph.MaximumNumberOfSamplePoints = 600
arrows = Show(glyph, view)
ColorBy(arrows, None)
arrows.AmbientColor = arrows.DiffuseColor = [1, 1, 1]
clock = AnnotateTimeFilter(registrationName="time", Input=reader)
clock.Format = "t = {time:.3f} s"
text = Show(clock, view)
text.Color = [0, 0, 0]
text.WindowLocation = "Upper Left Corner"
text.FontSize = 24
Render(view)  # the first Render resets the camera: set it afterwards
view.InteractionMode = "2D"
view.CameraParallelProjection = 1
view.CameraPosition = [0.111, 0.222, 10.0]
view.CameraFocalPoint = [0.111, 0.222, 0.0]
view.CameraViewUp = [0, 1, 0]
view.CameraParallelScale = 0.333
GetAnimationScene().UpdateAnimationUsingDataTimeSteps()
Render(view)
SaveState(template)

tree = ET.parse(template)
c_ids = {
    lut.SMProxy.GetGlobalIDAsString(),
    GetOpacityTransferFunction("c").SMProxy.GetGlobalIDAsString(),
}
session = sm.ActiveConnection.Session
# run-dependent values, and the time of this particular series (the scene follows the data)
DROP = {
    ("AnimationScene", "AnimationTime"),
    ("AnimationScene", "EndTime"),
    ("AnimationScene", "StartTime"),
    ("TimeKeeper", "Time"),
    ("RenderView", "ViewTime"),
    ("PVDReader", "CellArrayStatus"),
}
PLACEHOLDERS = {
    "0.111": "${cx}",
    "0.222": "${cy}",
    "0.333": "${scale}",
    "0.123": "${arrow_scale}",
    series: "${series}",
}
for el in tree.getroot().iter("Proxy"):
    if "group" not in el.attrib:
        continue
    proxy = session.GetRemoteObject(int(el.get("id")))
    for prop_el in [p for p in el if p.tag == "Property"]:
        for domain in [d for d in prop_el if d.tag == "Domain"]:
            prop_el.remove(domain)
        prop = proxy.GetProperty(prop_el.get("name")) if proxy is not None else None
        if (el.get("type"), prop_el.get("name")) in DROP or (
            prop is not None and (prop.GetInformationOnly() or prop.IsValueDefault())
        ):
            el.remove(prop_el)
            continue
        c_range = el.get("id") in c_ids
        for e in prop_el.iter("Element"):
            value = e.get("value")
            if value in PLACEHOLDERS:
                e.set("value", PLACEHOLDERS[value])
            elif c_range and prop_el.get("name") in ("RGBPoints", "Points"):
                stride = 4
                if int(e.get("index")) % stride == 0:  # an x of (x, r, g, b) or (x, y, m, s)
                    e.set(
                        "value",
                        "${c_star}" if float(value) == 1 else f"${{c{round(float(value) * 4)}}}",
                    )
            elif prop_el.get("name") in ("DataRangeMax",) or (
                el.get("type") == "TransferFunction2D"
                and prop_el.get("name") == "Range"
                and e.get("index") == "1"
            ):
                e.set("value", "${c_star}")
    # the FV series is image data, the FEM one unstructured: the surface representation that
    # takes both (ParaView picks one by the data type only when it shows a source itself)
    if el.get("type") == "UniformGridRepresentation":
        el.set("type", "GeometryRepresentation")
for item in tree.getroot().iter("Item"):
    if "logname" in item.attrib:
        item.set("logname", item.get("logname").replace("UniformGrid", "Geometry"))
ET.indent(tree)
tree.write(template, xml_declaration=True, encoding="utf-8")
