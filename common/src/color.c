/* color.c: sRGB <-> linear light, the IEC 61966-2-1 piecewise curve.
 *
 *   decode:  c <= 0.04045 ? c / 12.92 : ((c + 0.055) / 1.055)^2.4
 *   encode:  l <= 0.0031308 ? 12.92 l : 1.055 l^(1/2.4) - 0.055
 *
 * Why a table: fct_srgb_to_linear_n runs on every pixel of 90 full-size
 * photographs per tile (~1.4 G values), and almost all of them came from
 * 8-bit JPEG codes, i.e. v = k / 255 exactly as the image adapter computes
 * it.  For those a 256-entry constant table (generated from the formula,
 * checked entry by entry in unit.color; no mutable global, no init race)
 * gives the exact formula value.
 * Whether v is such a code is tested cheaply: k = lrintf (v * 255) and
 * k / 255.0f == v bit for bit.  Any other value (16-bit PNG, TIFF float,
 * out-of-range) takes the formula in double precision, so the result never
 * depends on which path ran.
 *
 * Out-of-range inputs: the curve is extended by odd symmetry for negatives
 * (sign preserved) and by the power law above 1, which is what scRGB does;
 * NaN stays NaN.
 */
#include "facture/color.h"

#include <math.h>
#include <stdint.h>

/* FCT_SRGB8_TO_LINEAR[k] = decode (k / 255.0f) rounded to float.  Generated
 * once from decode() below in double precision and printed with 9 significant
 * digits (enough to round-trip a float); unit.color checks every entry
 * against the formula, so a wrong table cannot pass. */
static const float FCT_SRGB8_TO_LINEAR[256]
    = { 0.00000000e+00f, 3.03526991e-04f, 6.07053982e-04f, 9.10580973e-04f, 1.21410796e-03f,
        1.51763496e-03f, 1.82116195e-03f, 2.12468882e-03f, 2.42821593e-03f, 2.73174304e-03f,
        3.03526991e-03f, 3.34653584e-03f, 3.67650739e-03f, 4.02471703e-03f, 4.39144205e-03f,
        4.77695372e-03f, 5.18151699e-03f, 5.60539216e-03f, 6.04883349e-03f, 6.51209103e-03f,
        6.99541066e-03f, 7.49903219e-03f, 8.02319311e-03f, 8.56812578e-03f, 9.13405884e-03f,
        9.72121768e-03f, 1.03298230e-02f, 1.09600946e-02f, 1.16122449e-02f, 1.22864889e-02f,
        1.29830325e-02f, 1.37020834e-02f, 1.44438446e-02f, 1.52085163e-02f, 1.59962941e-02f,
        1.68073773e-02f, 1.76419560e-02f, 1.85002219e-02f, 1.93823632e-02f, 2.02885643e-02f,
        2.12190114e-02f, 2.21738853e-02f, 2.31533684e-02f, 2.41576340e-02f, 2.51868609e-02f,
        2.62412224e-02f, 2.73208935e-02f, 2.84260400e-02f, 2.95568351e-02f, 3.07134446e-02f,
        3.18960324e-02f, 3.31047662e-02f, 3.43398079e-02f, 3.56013142e-02f, 3.68894525e-02f,
        3.82043719e-02f, 3.95462364e-02f, 4.09151986e-02f, 4.23114114e-02f, 4.37350310e-02f,
        4.51862030e-02f, 4.66650873e-02f, 4.81718257e-02f, 4.97065671e-02f, 5.12694642e-02f,
        5.28606512e-02f, 5.44802807e-02f, 5.61284944e-02f, 5.78054376e-02f, 5.95112443e-02f,
        6.12460598e-02f, 6.30100220e-02f, 6.48032725e-02f, 6.66259453e-02f, 6.84781745e-02f,
        7.03601018e-02f, 7.22718537e-02f, 7.42135718e-02f, 7.61853904e-02f, 7.81874284e-02f,
        8.02198276e-02f, 8.22827145e-02f, 8.43762159e-02f, 8.65004659e-02f, 8.86555910e-02f,
        9.08417180e-02f, 9.30589661e-02f, 9.53074694e-02f, 9.75873545e-02f, 9.98987332e-02f,
        1.02241740e-01f, 1.04616493e-01f, 1.07023105e-01f, 1.09461717e-01f, 1.11932434e-01f,
        1.14435382e-01f, 1.16970673e-01f, 1.19538434e-01f, 1.22138776e-01f, 1.24771819e-01f,
        1.27437681e-01f, 1.30136475e-01f, 1.32868320e-01f, 1.35633335e-01f, 1.38431624e-01f,
        1.41263291e-01f, 1.44128472e-01f, 1.47027269e-01f, 1.49959788e-01f, 1.52926162e-01f,
        1.55926466e-01f, 1.58960834e-01f, 1.62029386e-01f, 1.65132195e-01f, 1.68269396e-01f,
        1.71441108e-01f, 1.74647406e-01f, 1.77888423e-01f, 1.81164250e-01f, 1.84474990e-01f,
        1.87820777e-01f, 1.91201687e-01f, 1.94617838e-01f, 1.98069319e-01f, 2.01556250e-01f,
        2.05078736e-01f, 2.08636865e-01f, 2.12230757e-01f, 2.15860531e-01f, 2.19526231e-01f,
        2.23227978e-01f, 2.26965904e-01f, 2.30740070e-01f, 2.34550610e-01f, 2.38397598e-01f,
        2.42281154e-01f, 2.46201351e-01f, 2.50158310e-01f, 2.54152119e-01f, 2.58182883e-01f,
        2.62250692e-01f, 2.66355634e-01f, 2.70497829e-01f, 2.74677336e-01f, 2.78894305e-01f,
        2.83148766e-01f, 2.87440866e-01f, 2.91770667e-01f, 2.96138287e-01f, 3.00543815e-01f,
        3.04987341e-01f, 3.09468955e-01f, 3.13988745e-01f, 3.18546802e-01f, 3.23143244e-01f,
        3.27778131e-01f, 3.32451552e-01f, 3.37163657e-01f, 3.41914445e-01f, 3.46704096e-01f,
        3.51532638e-01f, 3.56400162e-01f, 3.61306816e-01f, 3.66252631e-01f, 3.71237695e-01f,
        3.76262158e-01f, 3.81326050e-01f, 3.86429459e-01f, 3.91572505e-01f, 3.96755248e-01f,
        4.01977807e-01f, 4.07240242e-01f, 4.12542641e-01f, 4.17885095e-01f, 4.23267692e-01f,
        4.28690523e-01f, 4.34153676e-01f, 4.39657211e-01f, 4.45201218e-01f, 4.50785816e-01f,
        4.56411034e-01f, 4.62077022e-01f, 4.67783809e-01f, 4.73531514e-01f, 4.79320198e-01f,
        4.85149950e-01f, 4.91020888e-01f, 4.96933013e-01f, 5.02886474e-01f, 5.08881330e-01f,
        5.14917672e-01f, 5.20995617e-01f, 5.27115166e-01f, 5.33276439e-01f, 5.39479494e-01f,
        5.45724511e-01f, 5.52011430e-01f, 5.58340430e-01f, 5.64711511e-01f, 5.71124852e-01f,
        5.77580452e-01f, 5.84078431e-01f, 5.90618849e-01f, 5.97201824e-01f, 6.03827357e-01f,
        6.10495567e-01f, 6.17206573e-01f, 6.23960435e-01f, 6.30757153e-01f, 6.37596905e-01f,
        6.44479692e-01f, 6.51405632e-01f, 6.58374846e-01f, 6.65387332e-01f, 6.72443151e-01f,
        6.79542482e-01f, 6.86685324e-01f, 6.93871796e-01f, 7.01101899e-01f, 7.08375812e-01f,
        7.15693533e-01f, 7.23055124e-01f, 7.30460763e-01f, 7.37910450e-01f, 7.45404243e-01f,
        7.52942204e-01f, 7.60524511e-01f, 7.68151164e-01f, 7.75822222e-01f, 7.83537805e-01f,
        7.91297972e-01f, 7.99102724e-01f, 8.06952298e-01f, 8.14846575e-01f, 8.22785735e-01f,
        8.30769897e-01f, 8.38799000e-01f, 8.46873224e-01f, 8.54992628e-01f, 8.63157213e-01f,
        8.71367097e-01f, 8.79622400e-01f, 8.87923121e-01f, 8.96269381e-01f, 9.04661179e-01f,
        9.13098633e-01f, 9.21581864e-01f, 9.30110872e-01f, 9.38685715e-01f, 9.47306514e-01f,
        9.55973327e-01f, 9.64686275e-01f, 9.73445296e-01f, 9.82250571e-01f, 9.91102099e-01f,
        1.00000000e+00f };

static double
decode (double c)
{
  double a = fabs (c);
  double l = a <= 0.04045 ? a / 12.92 : pow ((a + 0.055) / 1.055, 2.4);
  return c < 0 ? -l : l;
}

static double
encode (double l)
{
  double a = fabs (l);
  double c = a <= 0.0031308 ? 12.92 * a : 1.055 * pow (a, 1.0 / 2.4) - 0.055;
  return l < 0 ? -c : c;
}

float
fct_srgb_to_linear (float v)
{
  if (isnan (v))
    return v;
  return (float)decode (v);
}

float
fct_linear_to_srgb (float v)
{
  if (isnan (v))
    return v;
  return (float)encode (v);
}

void
fct_srgb_to_linear_n (float *v, size_t n)
{
  for (size_t i = 0; i < n; i++)
    {
      float x = v[i];
      /* The range test first keeps lrintf defined and rejects NaN. */
      if (x >= 0.0f && x <= 1.0f)
        {
          long k = lrintf (x * 255.0f);
          if ((float)k / 255.0f == x)
            {
              v[i] = FCT_SRGB8_TO_LINEAR[k];
              continue;
            }
        }
      v[i] = fct_srgb_to_linear (x);
    }
}

void
fct_linear_to_srgb_n (float *v, size_t n)
{
  for (size_t i = 0; i < n; i++)
    v[i] = fct_linear_to_srgb (v[i]);
}
