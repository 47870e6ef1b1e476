/* vec.h: small vector values shared by the science code. */
#ifndef FACTURE_VEC_H
#define FACTURE_VEC_H

#include <math.h>

typedef struct {
  double x, y, z;
} fct_vec3_t;

static inline fct_vec3_t
fct_vec3 (double x, double y, double z)
{
  fct_vec3_t v = { x, y, z };
  return v;
}

static inline double
fct_vec3_dot (fct_vec3_t a, fct_vec3_t b)
{
  return a.x * b.x + a.y * b.y + a.z * b.z;
}

static inline double
fct_vec3_len (fct_vec3_t a)
{
  return sqrt (fct_vec3_dot (a, a));
}

static inline fct_vec3_t
fct_vec3_sub (fct_vec3_t a, fct_vec3_t b)
{
  return fct_vec3 (a.x - b.x, a.y - b.y, a.z - b.z);
}

static inline fct_vec3_t
fct_vec3_scale (fct_vec3_t a, double s)
{
  return fct_vec3 (a.x * s, a.y * s, a.z * s);
}

/* a / |a|, or (0,0,0) when |a| is zero. */
static inline fct_vec3_t
fct_vec3_normalize (fct_vec3_t a)
{
  double l = fct_vec3_len (a);
  return l > 0 ? fct_vec3_scale (a, 1.0 / l) : fct_vec3 (0, 0, 0);
}

/* Angle between two unit vectors, in degrees. */
static inline double
fct_vec3_angle_deg (fct_vec3_t a, fct_vec3_t b)
{
  double c = fct_vec3_dot (a, b);
  c = c > 1 ? 1 : (c < -1 ? -1 : c);
  return acos (c) * (180.0 / M_PI);
}

#endif
