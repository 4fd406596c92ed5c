// femgran channel: flat or sloped, structured quadrilaterals/triangles or unstructured triangles.
//
// The gmsh-language twin of femgran.meshing.build_gmsh_model: same points, lines, surfaces,
// transfinite counts, size fields and physical groups, in the same order, so that both give
// the same mesh (tests/unit/test_meshing.py checks it). Change one, change the other.
//
// Parameters (SI units; defaults below, override any of them on the command line):
//   gmsh meshes/channel.geo -2 -setnumber kind 2 -setnumber slope 10 -setnumber slope_length 0.1
//   L             m    horizontal length of the channel, x in [0, L]
//   H             m    height of the channel above its (lowest) bed
//   h             m    target cell size
//   kind          -    0 = "quad", 1 = "tri", 2 = "unstructured"
//   slope         deg  angle of the inclined reach at x = 0 (0 = flat channel)
//   slope_length  m    horizontal extent of the inclined reach
//   refine        -    "unstructured": cell size h/refine near the bed and in the column box
//   column_x0     m    column length (refined box x in [0, column_x0])
//   column_h0     m    column height (refined box y in [0, rise + column_h0])
//   column_start  m    x of the column's upstream end (the outline "unstructured" follows)
// The parameters are not validated here: femgran.meshing.ChannelSpec.validate is the rule.
//
// Tags: curves bottom = 1, right = 2, top = 3, left = 4, slope_bed = 5; surface channel = 1.

If (!Exists(L)) L = 0.3; EndIf
If (!Exists(H)) H = 0.1; EndIf
If (!Exists(h)) h = 0.01; EndIf
If (!Exists(kind)) kind = 0; EndIf
If (!Exists(slope)) slope = 0; EndIf
If (!Exists(slope_length)) slope_length = 0; EndIf
If (!Exists(refine)) refine = 1; EndIf
If (!Exists(column_x0)) column_x0 = 0; EndIf
If (!Exists(column_h0)) column_h0 = 0; EndIf
If (!Exists(column_start)) column_start = 0; EndIf

sloped = (slope > 0);
rise = sloped ? slope_length * Tan(slope * Pi / 180) : 0;
top = rise + H;
sl = slope_length;
ny = Max(1, Floor(top / h + 0.5));

// An unstructured channel follows the outline of the column [column_start, column_x0] x
// [b(x), b(x) + column_h0] (b the bed; on the sloped channel a column on the reach only):
// the boundary is split at the column's corners on it, the column's other edges are embedded.
conform = (kind == 2 && column_x0 > column_start && column_h0 > 0 && column_h0 < H &&
           (!sloped || column_x0 < sl));

If (conform)
  xs = column_start; xe = column_x0; h0 = column_h0;
  bed_end = sloped ? sl : L;
  bs = sloped ? rise * (1 - xs / Max(sl, 1e-300)) : 0;
  be = sloped ? rise * (1 - xe / Max(sl, 1e-300)) : 0;
  g0 = sloped ? 5 : 1;  // group of the lines from the left wall's foot: slope_bed or bottom
  // the boundary counter-clockwise from the left wall's foot; grp: group of the next line
  // (1 bottom, 2 right, 3 top, 4 left, 5 slope_bed)
  ring[] = {}; grp[] = {};
  pt = newp; Point(pt) = {0, rise, 0}; ring[] += pt; grp[] += g0;
  If (xs > 0)
    pt = newp; Point(pt) = {xs, bs, 0}; ring[] += pt; grp[] += g0; cA = pt;
  EndIf
  If (xe < bed_end)
    pt = newp; Point(pt) = {xe, be, 0}; ring[] += pt; grp[] += g0; cB = pt;
  EndIf
  If (sloped)
    pt = newp; Point(pt) = {sl, 0, 0}; ring[] += pt; grp[] += 1;
  EndIf
  pt = newp; Point(pt) = {L, 0, 0}; ring[] += pt; grp[] += 2;
  If (xe >= bed_end)
    pt = newp; Point(pt) = {L, h0, 0}; ring[] += pt; grp[] += 2; cD = pt;
  EndIf
  pt = newp; Point(pt) = {L, top, 0}; ring[] += pt; grp[] += 3;
  If (sloped)
    pt = newp; Point(pt) = {sl, top, 0}; ring[] += pt; grp[] += 3;
  EndIf
  pt = newp; Point(pt) = {0, top, 0}; ring[] += pt; grp[] += 4;
  If (xs == 0)
    pt = newp; Point(pt) = {0, rise + h0, 0}; ring[] += pt; grp[] += 4; cC = pt;
  EndIf
  If (xs > 0)
    cC = newp; Point(cC) = {xs, bs + h0, 0};
  EndIf
  If (xe < bed_end)
    cD = newp; Point(cD) = {xe, be + h0, 0};
  EndIf
  bottom[] = {}; right[] = {}; top_lines[] = {}; left[] = {}; slope_bed[] = {}; loop[] = {};
  nring = #ring[];
  For k In {0 : nring - 1}
    ln = newl; Line(ln) = {ring[k], ring[(k + 1) % nring]};
    loop[] += ln;
    If (grp[k] == 1) bottom[] += ln; EndIf
    If (grp[k] == 2) right[] += ln; EndIf
    If (grp[k] == 3) top_lines[] += ln; EndIf
    If (grp[k] == 4) left[] += ln; EndIf
    If (grp[k] == 5) slope_bed[] += ln; EndIf
  EndFor
  embedded[] = {};
  If (xs > 0)
    ln = newl; Line(ln) = {cA, cC}; embedded[] += ln;  // upstream face
  EndIf
  ln = newl; Line(ln) = {cC, cD}; embedded[] += ln;  // top
  If (xe < bed_end)
    ln = newl; Line(ln) = {cD, cB}; embedded[] += ln;  // downstream face
  EndIf
  Curve Loop(1) = {loop[]};
  Plane Surface(1) = {1};
  surfaces[] = {1};
  bed[] = {slope_bed[], bottom[]};
ElseIf (!sloped)
  Point(1) = {0, 0, 0};
  Point(2) = {L, 0, 0};
  Point(3) = {L, top, 0};
  Point(4) = {0, top, 0};
  Line(1) = {1, 2};  // bottom
  Line(2) = {2, 3};  // right
  Line(3) = {3, 4};  // top
  Line(4) = {4, 1};  // left
  Curve Loop(1) = {1, 2, 3, 4};
  Plane Surface(1) = {1};
  bottom[] = {1}; right[] = {2}; top_lines[] = {3}; left[] = {4}; slope_bed[] = {};
  surfaces[] = {1};
  bed[] = {1};
  If (kind != 2)
    nx = Max(1, Floor(L / h + 0.5));
    Transfinite Curve{1, 3} = nx + 1;
    Transfinite Curve{2, 4} = ny + 1;
  EndIf
Else
  Point(1) = {0, rise, 0};
  Point(2) = {sl, 0, 0};
  Point(3) = {L, 0, 0};
  Point(4) = {L, top, 0};
  Point(5) = {sl, top, 0};
  Point(6) = {0, top, 0};
  Line(1) = {1, 2};  // slope_bed
  Line(2) = {2, 3};  // bottom (run-out)
  Line(3) = {3, 4};  // right
  Line(4) = {4, 5};  // top over the run-out
  Line(5) = {5, 6};  // top over the reach
  Line(6) = {6, 1};  // left
  slope_bed[] = {1}; bottom[] = {2}; right[] = {3}; top_lines[] = {4, 5}; left[] = {6};
  bed[] = {1, 2};
  If (kind != 2)
    // Two four-cornered patches sharing x = slope_length, so that each can be transfinite.
    Line(7) = {2, 5};
    Curve Loop(1) = {1, 7, 5, 6};
    Curve Loop(2) = {2, 3, 4, -7};
    Plane Surface(1) = {1};
    Plane Surface(2) = {2};
    surfaces[] = {1, 2};
    nx_slope = Max(1, Floor(sl / h + 0.5));
    nx_runout = Max(1, Floor((L - sl) / h + 0.5));
    Transfinite Curve{1, 5} = nx_slope + 1;
    Transfinite Curve{2, 4} = nx_runout + 1;
    // Opposite sides need equal counts: the lower left wall gets thinner rows.
    Transfinite Curve{3, 6, 7} = ny + 1;
  Else
    Curve Loop(1) = {1, 2, 3, 4, 5, 6};
    Plane Surface(1) = {1};
    surfaces[] = {1};
  EndIf
EndIf

If (kind != 2)
  Transfinite Surface{surfaces[]};
  If (kind == 0)
    Recombine Surface{surfaces[]};
  EndIf
EndIf

Physical Curve("bottom", 1) = {bottom[]};
Physical Curve("right", 2) = {right[]};
Physical Curve("top", 3) = {top_lines[]};
Physical Curve("left", 4) = {left[]};
If (sloped)
  Physical Curve("slope_bed", 5) = {slope_bed[]};
EndIf
Physical Surface("channel", 1) = {surfaces[]};
If (conform)
  Curve{embedded[]} In Surface{1};
EndIf

If (kind == 2)
  // Size h/refine within h of the bed, growing linearly to h at 4 h; the column box
  // likewise, with a 4 h transition layer. Only the field decides the size.
  fine = h / refine;
  bed_length = (L - (sloped ? sl : 0)) + (sloped ? sl / Cos(slope * Pi / 180) : 0);
  Field[1] = Distance;
  Field[1].CurvesList = {bed[]};
  Field[1].Sampling = Ceil(2 * bed_length / fine) + 1;
  Field[2] = Threshold;
  Field[2].InField = 1;
  Field[2].SizeMin = fine;
  Field[2].SizeMax = h;
  Field[2].DistMin = h;
  Field[2].DistMax = 4 * h;
  fields[] = {2};
  If (column_x0 > 0 && column_h0 > 0)
    Field[3] = Box;
    Field[3].VIn = fine;
    Field[3].VOut = h;
    Field[3].XMin = 0;
    Field[3].XMax = column_x0;
    Field[3].YMin = 0;
    Field[3].YMax = rise + column_h0;
    Field[3].Thickness = 4 * h;
    fields[] += {3};
  EndIf
  Field[4] = Min;
  Field[4].FieldsList = {fields[]};
  Background Field = 4;
  Mesh.MeshSizeExtendFromBoundary = 0;
  Mesh.MeshSizeFromPoints = 0;
  Mesh.MeshSizeFromCurvature = 0;
  Mesh.Algorithm = 6;  // frontal-Delaunay
EndIf
