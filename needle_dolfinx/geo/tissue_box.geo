// Tissue box W x D x H (m), optionally cut into horizontal layers, whose top face carries
// the needle contact point N_C as a mesh vertex, with a finer size along the needle path
// (the 3D counterpart of tissue_block.geo and layered_block.geo).
// Open it in the gmsh GUI to inspect; needle_dolfinx.geometry.tissue_box sets the
// parameters below through "-setnumber NAME VALUE".
//
// The needle axis leaves N_C = (XC, YC, H) along
//   n = (sin(theta) cos(phi), sin(theta) sin(phi), -cos(theta)),
// theta_deg from the downward vertical, phi_deg the azimuth from +x towards +y.
//
// Size: h far from the path, h_path within path_width of the path segment
// N_C .. N_C + path_depth n, growing linearly with the distance to h at
// path_width + transition (the Threshold field below); h_path = 0: uniform h.
//
// Physical groups: volume 1 "tissue" (NI = 0), or volumes 11 + i for layer i (0 at the
// top, NI >= 1); surfaces 1 "bottom" (z = 0), 2 "right" (x = W), 3 "top" (z = H),
// 4 "left" (x = 0), 6 "front" (y = 0), 7 "back" (y = D); point 5 "N_C".
// Pk = 1 embeds the point where the needle axis crosses interface k as a mesh vertex.
SetFactory("OpenCASCADE");
DefineConstant[
  W = 0.08,            // width along x (m)
  D = 0.08,            // depth along y (m)
  H = 0.08,            // height along z (m); the top face is z = H
  XC = 0.04,           // x of N_C on the top face (m)
  YC = 0.04,           // y of N_C on the top face (m)
  h = 0.008,           // element size far from the path (m)
  h_path = 0,          // element size along the needle path (m); 0: no refinement
  theta_deg = 0,       // needle angle from the downward vertical (deg)
  phi_deg = 0,         // needle azimuth from +x towards +y (deg)
  path_depth = 0.04,   // length of the refined path from N_C (m)
  path_width = 0.002,  // distance from the path within which the size is h_path (m)
  transition = 0.012,  // distance over which the size grows from h_path to h (m)
  NI = 0,              // number of interfaces (0 to 6): NI + 1 layers
  D1 = 0, D2 = 0, D3 = 0, D4 = 0, D5 = 0, D6 = 0,  // interface depths below the top (m)
  P1 = 0, P2 = 0, P3 = 0, P4 = 0, P5 = 0, P6 = 0   // 1: a vertex where the axis crosses interface k
];

dl[] = {D1, D2, D3, D4, D5, D6};
// Layers top to bottom: layer k spans z in [H - d_{k+1}, H - d_k], d_0 = 0, d_{NI+1} = H.
zt[] = {H};
For k In {1:NI}
  zt[] += {H - dl[k - 1]};
EndFor
zt[] += {0};
For k In {0:NI}
  Box(k + 1) = {0, 0, zt[k + 1], W, D, zt[k] - zt[k + 1]};
EndFor
If (NI > 0)
  // Shared interfaces: one conforming mesh across the layers.
  BooleanFragments{ Volume{1:NI + 1}; Delete; }{}
EndIf

// Bounding-box queries: OCC boxes come slightly enlarged, so the margin is not tiny.
eps = 1e-4 * (W + D + H);
top[] = Surface In BoundingBox{-eps, -eps, H - eps, W + eps, D + eps, H + eps};
pc = newp;
Point(pc) = {XC, YC, H, h};
Point{pc} In Surface{top[0]};
// The axis' crossing of an interface with a puncture force is a vertex of it, as N_C is of
// the top face: the centre of the tip's footprint there.
pl[] = {P1, P2, P3, P4, P5, P6};
For k In {1:NI}
  If (pl[k - 1] > 0)
    tk = dl[k - 1] / Cos(theta_deg * Pi / 180);
    zk = H - dl[k - 1];
    srf[] = Surface In BoundingBox{-eps, -eps, zk - eps, W + eps, D + eps, zk + eps};
    pk = newp;
    Point(pk) = {XC + tk * Sin(theta_deg * Pi / 180) * Cos(phi_deg * Pi / 180),
                 YC + tk * Sin(theta_deg * Pi / 180) * Sin(phi_deg * Pi / 180), zk, h};
    Point{pk} In Surface{srf[0]};
  EndIf
EndFor

For k In {0:NI}
  If (NI == 0)
    Physical Volume("tissue", 1) = {1};
  Else
    lay[] = Volume In BoundingBox{-eps, -eps, zt[k + 1] - eps, W + eps, D + eps, zt[k] + eps};
    Physical Volume(Sprintf("layer%g", k), 11 + k) = {lay[]};
  EndIf
EndFor

Physical Surface("bottom", 1) = Surface In BoundingBox{-eps, -eps, -eps, W + eps, D + eps, eps};
Physical Surface("right", 2) = Surface In BoundingBox{W - eps, -eps, -eps, W + eps, D + eps, H + eps};
Physical Surface("top", 3) = {top[]};
Physical Surface("left", 4) = Surface In BoundingBox{-eps, -eps, -eps, eps, D + eps, H + eps};
Physical Surface("front", 6) = Surface In BoundingBox{-eps, -eps, -eps, W + eps, eps, H + eps};
Physical Surface("back", 7) = Surface In BoundingBox{-eps, D - eps, -eps, W + eps, D + eps, H + eps};
Physical Point("N_C", 5) = {pc};

If (h_path > 0)
  // The path is a helper curve outside every physical group: it shapes the size
  // field only and is not exported to DOLFINx.
  th = theta_deg * Pi / 180;
  ph = phi_deg * Pi / 180;
  pe = newp;
  Point(pe) = {XC + path_depth * Sin(th) * Cos(ph), YC + path_depth * Sin(th) * Sin(ph),
               H - path_depth * Cos(th), h_path};
  pa = newp;
  Point(pa) = {XC, YC, H, h_path};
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
