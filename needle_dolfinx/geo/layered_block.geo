// Layered tissue block W x H (m): horizontal layer interfaces at depths D1 < D2 < ...
// below the top surface (e.g. skin 2 mm, fat, muscle), each layer its own physical
// surface; the top edge carries the needle contact point N_C as a mesh vertex (paper
// Fig. 4), with an optional finer size along the needle path, as in tissue_block.geo.
// Open it in the gmsh GUI to inspect; needle_dolfinx.geometry.layered_mesh sets the
// parameters below through "-setnumber NAME VALUE".
//
// Physical groups: surface 11 + i for layer i (0 at the top); curves 1 "bottom",
// 2 "right", 3 "top", 4 "left" (the same tags as tissue_block.geo); point 5 "N_C".
DefineConstant[
  W = 0.08,          // width (m)
  H = 0.08,          // height (m)
  XC = 0.04,         // x of N_C on the top edge (m)
  h = 0.002,         // target element size (m)
  h_path = 0,        // element size along the needle path (m); 0: no refinement
  theta_deg = 90,    // needle angle to the +x axis, pointing into the tissue (deg)
  path_depth = 0.04, // length of the refined path from N_C (m)
  path_width = 0.004,// half-width of the refined band (m)
  NI = 2,            // number of interfaces (0 to 6): NI + 1 layers
  D1 = 0.002,        // depth of interface 1 below the top (m), D1 < D2 < ... < H
  D2 = 0.012,
  D3 = 0, D4 = 0, D5 = 0, D6 = 0
];

hc = h;
If (h_path > 0)
  hc = h_path;
EndIf

dl[] = {D1, D2, D3, D4, D5, D6};
// y of the levels: y[0] = H (top), y[k] = H - D_k, y[NI + 1] = 0 (bottom)
yl[] = {H};
For k In {1:NI}
  yl[] += {H - dl[k - 1]};
EndFor
yl[] += {0};

// Left and right points of every level.
For k In {0:NI + 1}
  pl[k] = newp; Point(pl[k]) = {0, yl[k], 0, h};
  pr[k] = newp; Point(pr[k]) = {W, yl[k], 0, h};
EndFor
pc = newp; Point(pc) = {XC, H, 0, hc};

// Boundary pieces: right segments upwards, left segments downwards, the top split at N_C.
For k In {0:NI}
  lr[k] = newl; Line(lr[k]) = {pr[k + 1], pr[k]};   // right, layer k
  ll[k] = newl; Line(ll[k]) = {pl[k], pl[k + 1]};   // left, layer k
EndFor
lt1 = newl; Line(lt1) = {pr[0], pc};
lt2 = newl; Line(lt2) = {pc, pl[0]};
lb = newl; Line(lb) = {pl[NI + 1], pr[NI + 1]};
// Interfaces, left to right.
For k In {1:NI}
  li[k] = newl; Line(li[k]) = {pl[k], pr[k]};
EndFor

// Layer k lies between level k (above) and level k + 1 (below); counterclockwise loops.
For k In {0:NI}
  If (k == NI)
    lower = lb;
  Else
    lower = li[k + 1];
  EndIf
  If (k == 0)
    cl = newll; Curve Loop(cl) = {lower, lr[k], lt1, lt2, ll[k]};
  Else
    cl = newll; Curve Loop(cl) = {lower, lr[k], -li[k], ll[k]};
  EndIf
  sl[k] = news; Plane Surface(sl[k]) = {cl};
  Physical Surface(Sprintf("layer%g", k), 11 + k) = {sl[k]};
EndFor

Physical Curve("bottom", 1) = {lb};
Physical Curve("right", 2) = {lr[]};
Physical Curve("top", 3) = {lt1, lt2};
Physical Curve("left", 4) = {ll[]};
Physical Point("N_C", 5) = {pc};

If (h_path > 0)
  // The path is a helper curve outside every physical group: it shapes the size
  // field only and is not exported to DOLFINx.
  th = theta_deg * Pi / 180;
  pe = newp; Point(pe) = {XC + path_depth * Cos(th), H - path_depth * Sin(th), 0, hc};
  lp = newl; Line(lp) = {pc, pe};
  Field[1] = Distance;
  Field[1].EdgesList = {lp};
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
