// Tissue block W x H (m) whose top edge carries the needle contact point N_C as a
// mesh vertex (paper Fig. 4), with an optional finer size along the needle path.
// Open it in the gmsh GUI to inspect; needle_dolfinx.geometry.tissue_mesh sets the
// parameters below through "-setnumber NAME VALUE".
//
// Physical groups: surface 1 "tissue"; curves 1 "bottom", 2 "right", 3 "top",
// 4 "left"; point 5 "N_C".
DefineConstant[
  W = 0.08,          // width (m)
  H = 0.08,          // height (m)
  XC = 0.04,         // x of N_C on the top edge (m)
  h = 0.002,         // target element size (m)
  h_path = 0,        // element size along the needle path (m); 0: no refinement
  theta_deg = 90,    // needle angle to the +x axis, pointing into the tissue (deg)
  path_depth = 0.04, // length of the refined path from N_C (m)
  path_width = 0.004 // half-width of the refined band (m)
];

hc = h;
If (h_path > 0)
  hc = h_path;
EndIf

Point(1) = {0, 0, 0, h};
Point(2) = {W, 0, 0, h};
Point(3) = {W, H, 0, h};
Point(4) = {XC, H, 0, hc};
Point(5) = {0, H, 0, h};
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
Physical Curve("left", 4) = {5};
Physical Point("N_C", 5) = {4};

If (h_path > 0)
  // The path is a helper curve outside every physical group: it shapes the size
  // field only and is not exported to DOLFINx.
  th = theta_deg * Pi / 180;
  Point(10) = {XC + path_depth * Cos(th), H - path_depth * Sin(th), 0, hc};
  Line(10) = {4, 10};
  Field[1] = Distance;
  Field[1].EdgesList = {10};
  Field[1].NNodesByEdge = 200;
  Field[2] = Threshold;
  Field[2].IField = 1;
  Field[2].LcMin = h_path;
  Field[2].LcMax = h;
  Field[2].DistMin = path_width;
  Field[2].DistMax = 2 * path_width + 4 * h;
  Background Field = 2;
  Mesh.CharacteristicLengthExtendFromBoundary = 0;
EndIf
Mesh.CharacteristicLengthMax = h;
