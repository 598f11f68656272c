// Tissue cylinder of radius R and height H (m), its axis the z axis (x = y = 0), whose top
// face carries the needle contact point N_C = (0, 0, H) as a mesh vertex, with a finer
// size along the needle path: the 3D twin of axisym_block.geo (the box's counterpart,
// tissue_box.geo, for a round block).
// Open it in the gmsh GUI to inspect; needle_dolfinx.geometry.tissue_box sets the
// parameters below through "-setnumber NAME VALUE".
//
// The needle axis leaves N_C along
//   n = (sin(theta) cos(phi), sin(theta) sin(phi), -cos(theta)),
// theta_deg from the downward vertical, phi_deg the azimuth from +x towards +y.
// Size: h far from the path, h_path within path_width of the path segment
// N_C .. N_C + path_depth n, growing linearly with the distance to h at
// path_width + transition; h_path = 0: uniform h.
//
// A > 0 embeds the tube: the surface at the distance A (the needle's radius) from the axis,
// from the top face to tube_depth along n, the block fragmented by it (the core inside it
// tissue too), so the shaft's surface is a surface of the mesh, as the line r = A is a curve
// of axisym_block.geo.
//
// Physical groups: volume 1 "tissue"; surfaces 1 "bottom" (z = 0), 2 "side" (r = R),
// 3 "top" (z = H), 4 "tube" (A > 0: the tube's side, its end cap not); point 5 "N_C".
SetFactory("OpenCASCADE");
DefineConstant[
  R = 0.04,            // radius (m)
  H = 0.08,            // height along z (m); the top face is z = H
  h = 0.008,           // element size far from the path (m)
  h_path = 0,          // element size along the needle path (m); 0: no refinement
  theta_deg = 0,       // needle angle from the downward vertical (deg)
  phi_deg = 0,         // needle azimuth from +x towards +y (deg)
  path_depth = 0.04,   // length of the refined path from N_C (m)
  path_width = 0.002,  // distance from the path within which the size is h_path (m)
  transition = 0.012,  // distance over which the size grows from h_path to h (m)
  A = 0,               // the tube's radius (m); 0: no tube
  tube_depth = 0.01    // the tube's length along n from N_C (m)
];

Cylinder(1) = {0, 0, 0, 0, 0, H, R};
eps = 1e-4 * (R + H);
th = theta_deg * Pi / 180;
ph = phi_deg * Pi / 180;
nx = Sin(th) * Cos(ph);
ny = Sin(th) * Sin(ph);
nz = -Cos(th);
If (A > 0)
  // A tilted tube starts above the top face (its end disk clear of it), cut by the block.
  // OCC's bounding boxes of curved surfaces are loose by up to ~A: the tube's queries
  // take a margin of 2 A (the block's own surfaces are far larger).
  s0 = 0;
  If (theta_deg > 0)
    s0 = A * (Tan(th) + 1);
  EndIf
  Cylinder(2) = {-s0 * nx, -s0 * ny, H - s0 * nz, (s0 + tube_depth) * nx, (s0 + tube_depth) * ny,
                 (s0 + tube_depth) * nz, A};
  BooleanIntersection(3) = { Volume{2}; Delete; }{ Volume{1}; };
  BooleanFragments{ Volume{1}; Delete; }{ Volume{3}; Delete; }
  m = 2 * A;
  ex = tube_depth * nx;
  ey = tube_depth * ny;
  ez = H + tube_depth * nz;
  core[] = Volume In BoundingBox{Min(0, ex) - m, Min(0, ey) - m, ez - m, Max(0, ex) + m, Max(0, ey) + m,
                                 H + m};
  wall[] = Abs(Boundary{ Volume{core[]}; });
  cap[] = Surface In BoundingBox{ex - m, ey - m, ez - m, ex + m, ey + m, ez + m};
  ri = A / Cos(th) + m;
  mouth[] = Surface In BoundingBox{-ri, -ri, H - m, ri, ri, H + m};
  wall[] -= cap[];
  wall[] -= mouth[];
EndIf
et = eps;
If (A > 0)
  et = m;  // the fragmented faces' boxes are looser
EndIf
top[] = Surface In BoundingBox{-R - et, -R - et, H - et, R + et, R + et, H + et};
bottom[] = Surface In BoundingBox{-R - eps, -R - eps, -eps, R + eps, R + eps, eps};
all[] = Surface In BoundingBox{-R - eps, -R - eps, -eps, R + eps, R + eps, H + eps};
side[] = all[];
side[] -= top[];
side[] -= bottom[];
If (A > 0)
  side[] -= wall[];
  side[] -= cap[];
EndIf
pc = newp;
Point(pc) = {0, 0, H, h};
If (A > 0)
  Point{pc} In Surface{mouth[0]};
  Physical Volume("tissue", 1) = {Volume{:}};
  Physical Surface("tube", 4) = {wall[]};
Else
  Point{pc} In Surface{top[0]};
  Physical Volume("tissue", 1) = {1};
EndIf
Physical Surface("bottom", 1) = {bottom[]};
Physical Surface("side", 2) = {side[]};
Physical Surface("top", 3) = {top[]};
Physical Point("N_C", 5) = {pc};

If (h_path > 0)
  // The path is a helper curve outside every physical group: it shapes the size
  // field only and is not exported to DOLFINx.
  pe = newp;
  Point(pe) = {path_depth * Sin(th) * Cos(ph), path_depth * Sin(th) * Sin(ph),
               H - path_depth * Cos(th), h_path};
  pa = newp;
  Point(pa) = {0, 0, H, h_path};
  lp = newl;
  Line(lp) = {pa, pe};
  Field[1] = Distance;
  Field[1].EdgesList = {lp};
  Field[1].NNodesByEdge = 400;
  Field[2] = Threshold;
  Field[2].IField = 1;
  Field[2].LcMin = h_path;
  Field[2].LcMax = h;
  Field[2].DistMin = path_width;
  Field[2].DistMax = path_width + transition;
  Background Field = 2;
  Mesh.CharacteristicLengthExtendFromBoundary = 0;
  Mesh.CharacteristicLengthFromPoints = 0;
EndIf
Mesh.CharacteristicLengthMax = h;
