// Axisymmetric tissue block: the r-z half-plane [0, R] x [0, H] (m) of a cylinder of
// radius R, x = r (the axis is x = 0), y = z up. The needle's axis is the symmetry axis:
// N_C, where it meets the top surface, is the vertex (0, H); the shaft's surface r = A
// (the needle radius) meets the top at the vertex (A, H), where the Local Constraint
// Method's line starts; the line r = A is a curve of the mesh, refined along it and under
// the footprint, graded towards (A, H).
// Open it in the gmsh GUI to inspect; needle_dolfinx.geometry.axisym_mesh sets the
// parameters below through "-setnumber NAME VALUE".
//
// Physical groups: surface 1 "tissue"; curves 1 "bottom", 2 "right" (r = R), 3 "top",
// 4 "axis" (r = 0); points 5 "N_C" (on the axis), 6 "shaft" (r = A on the top).
DefineConstant[
  R = 0.04,          // block radius (m)
  H = 0.08,          // height (m)
  A = 0.0005,        // needle radius: the shaft's surface r = A (m)
  h = 0.002,         // target element size (m)
  h_path = 0,        // element size along the shaft line (m); 0: no refinement
  path_depth = 0.04, // length of the refined line from the top (m)
  path_width = 0.004 // half-width of the refined band around it (m)
];

hc = h;
If (h_path > 0)
  hc = h_path;
EndIf

Point(1) = {0, 0, 0, h};
Point(2) = {R, 0, 0, h};
Point(3) = {R, H, 0, h};
Point(4) = {A, H, 0, hc};
Point(5) = {0, H, 0, hc};
Line(1) = {1, 2};
Line(2) = {2, 3};
Line(3) = {3, 4};
Line(4) = {4, 5};
Line(5) = {5, 1};
Curve Loop(1) = {1, 2, 3, 4, 5};
Plane Surface(1) = {1};

Physical Surface("tissue", 1) = {1};
Physical Curve("bottom", 1) = {1};
Physical Curve("right", 2) = {2};
Physical Curve("top", 3) = {3, 4};
Physical Curve("axis", 4) = {5};
Physical Point("N_C", 5) = {5};
Physical Point("shaft", 6) = {4};

If (h_path > 0)
  // The shaft line r = A is a curve of the mesh (embedded, outside every physical group):
  // the elements meet along it, so the kink of u_z across the friction's traction is
  // resolved. The size is h_path near it and near the tip's footprint (the top between the
  // axis and the shaft, line 4).
  Point(10) = {A, H - path_depth, 0, hc};
  Line(10) = {4, 10};
  Curve{10} In Surface{1};
  Field[1] = Distance;
  Field[1].EdgesList = {4, 10};
  Field[1].NNodesByEdge = 400;
  Field[2] = Threshold;
  Field[2].IField = 1;
  Field[2].LcMin = h_path;
  Field[2].LcMax = h;
  Field[2].DistMin = path_width;
  Field[2].DistMax = 2 * path_width + 4 * h;
  // Graded to h_path / 8 at the shaft's top, where the friction's traction meets the free
  // surface (and the footprint's edge): the surface's drag there sets the contact length.
  Field[3] = Distance;
  Field[3].PointsList = {4};
  Field[4] = Threshold;
  Field[4].IField = 3;
  Field[4].LcMin = h_path / 8;
  Field[4].LcMax = h;
  Field[4].DistMin = 0;
  Field[4].DistMax = 8 * h;
  Field[5] = Min;
  Field[5].FieldsList = {2, 4};
  Background Field = 5;
  Mesh.CharacteristicLengthExtendFromBoundary = 0;
EndIf
Mesh.CharacteristicLengthMax = h;
