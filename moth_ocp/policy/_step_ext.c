/* The policy controller's whole stroke in one C call (a tiny CPython extension, built by
   _controller.py): inputs from the state and the goal (translation-invariant, optional "drift"
   features and asinh compression), the network (a single-query kernel of moth_ocp.inference,
   ``wp_forward`` or ``one_forward`` of _kernels.c, called through its address), and the MPC's bounds.

   Step(fn, handle, H, prev, drift, dt, center, inv_scale, o_center, o_scale, owner): a callable
   s(x, goal, w, u) -> int.  x: 8 float64 (the state), goal: 8 H float64 (goal states at the next H
   stroke ends, row-major), w: 3 writable float64 (in: the previous scaled control, out: this
   stroke's), u: 3 writable float64 (out: F g*cm/s^2, alpha rad in [0, 2 pi), tau g*cm^2/s^2).
   Returns 0, or 1 + the index of a non-finite network input (then w keeps the previous control and
   u is made from it).  center / inv_scale: None, or d_in float64 each (asinh((z - center) *
   inv_scale)); o_center / o_scale: None, or 3 float64 each (w = o_center + o_scale sinh(y) of the
   network's output y).  owner is kept alive as long as s (it owns the kernel handle). */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stddef.h>
#include <string.h>

#define F_MAX 44300.0
#define TAU_MAX 1e5
#define MAX_IN 1024

typedef int (*one_fn)(void *, const double *, double *);

typedef struct {
  PyObject_HEAD
  vectorcallfunc vcall;
  one_fn fn;
  void *h;
  int H, prev, drift, d_in;
  double dt;
  double *center, *inv_scale; /* NULL: no input compression */
  double *o_center, *o_scale;  /* NULL: no label compression */
  PyObject *owner;
} Step;

static int buf(PyObject *o, Py_buffer *b, int writable, Py_ssize_t n, const char *what) {
  if (PyObject_GetBuffer(o, b, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0)) < 0)
    return -1;
  if (b->len != n * (Py_ssize_t)sizeof(double) || b->itemsize != 8 || (b->format && strcmp(b->format, "d"))) {
    PyBuffer_Release(b);
    PyErr_Format(PyExc_TypeError, "%s must be %zd float64 values", what, n);
    return -1;
  }
  return 0;
}

static int run(const Step *s, const double *x, const double *g, double *w, double *u) {
  double z[MAX_IN], y[3];
  static const int sidx[6] = {1, 3, 4, 5, 6, 7};
  int k, j, g0 = s->prev ? 9 : 6;
  for (j = 0; j < 6; ++j) z[j] = x[sidx[j]];
  if (s->prev)
    for (j = 0; j < 3; ++j) z[6 + j] = w[j];
  for (k = 0; k < s->H; ++k) {
    const double *gk = g + 8 * k;
    double *zk = z + g0 + 5 * k, kd = (k + 1) * s->dt;
    zk[0] = gk[0] - x[0];
    zk[1] = gk[2] - x[2];
    zk[2] = gk[1];
    zk[3] = gk[3];
    zk[4] = gk[4] - x[4];
    if (s->drift) {
      zk[0] -= kd * x[1];
      zk[1] -= kd * x[3];
      zk[2] -= x[1];
      zk[3] -= x[3];
      zk[4] -= kd * x[5];
    }
  }
  if (s->center)
    for (j = 0; j < s->d_in; ++j) z[j] = asinh((z[j] - s->center[j]) * s->inv_scale[j]);
  int rc = s->fn(s->h, z, y);
  if (rc < 0) return -1;
  if (rc == 0 && s->o_center)
    for (j = 0; j < 3; ++j) y[j] = s->o_center[j] + s->o_scale[j] * sinh(y[j]);
  double wx, wy, wt;
  if (rc == 0 && isfinite(y[0]) && isfinite(y[1]) && isfinite(y[2])) {
    wx = y[0], wy = y[1], wt = y[2];
  } else {
    wx = w[0], wy = w[1], wt = w[2];
    if (rc == 0) rc = 1 + s->d_in; /* finite inputs, non-finite output */
  }
  double r = hypot(wx, wy);
  if (r > 1.0) wx /= r, wy /= r, r = 1.0;
  wt = wt < -1.0 ? -1.0 : (wt > 1.0 ? 1.0 : wt);
  w[0] = wx, w[1] = wy, w[2] = wt;
  double a = atan2(wy, wx);
  if (a < 0.0) a += 2.0 * M_PI;
  if (a == 0.0) a = 0.0; /* no -0.0 */
  u[0] = r * F_MAX, u[1] = a, u[2] = wt * TAU_MAX;
  return rc;
}

static PyObject *step_vcall(PyObject *self, PyObject *const *args, size_t nargsf, PyObject *kw) {
  Step *s = (Step *)self;
  if ((kw && PyTuple_GET_SIZE(kw)) || PyVectorcall_NARGS(nargsf) != 4) {
    PyErr_SetString(PyExc_TypeError, "s(x, goal, w, u) takes 4 positional arguments");
    return NULL;
  }
  Py_buffer bx, bg, bw, bu;
  if (buf(args[0], &bx, 0, 8, "the state x") < 0) return NULL;
  if (buf(args[1], &bg, 0, 8 * (Py_ssize_t)s->H, "the goal (H x 8)") < 0) goto fail_x;
  if (buf(args[2], &bw, 1, 3, "w (the scaled control)") < 0) goto fail_g;
  if (buf(args[3], &bu, 1, 3, "u (the controls)") < 0) goto fail_w;
  int rc = run(s, (const double *)bx.buf, (const double *)bg.buf, (double *)bw.buf, (double *)bu.buf);
  PyBuffer_Release(&bu);
  PyBuffer_Release(&bw);
  PyBuffer_Release(&bg);
  PyBuffer_Release(&bx);
  if (rc < 0) return PyErr_NoMemory();
  return PyLong_FromLong(rc);
fail_w:
  PyBuffer_Release(&bw);
fail_g:
  PyBuffer_Release(&bg);
fail_x:
  PyBuffer_Release(&bx);
  return NULL;
}

static double *copy_vec(PyObject *o, Py_ssize_t n, const char *what) {
  Py_buffer b;
  if (buf(o, &b, 0, n, what) < 0) return NULL;
  double *v = PyMem_Malloc(sizeof(double) * (size_t)n);
  if (!v) {
    PyBuffer_Release(&b);
    PyErr_NoMemory();
    return NULL;
  }
  memcpy(v, b.buf, sizeof(double) * (size_t)n);
  PyBuffer_Release(&b);
  return v;
}

static PyObject *step_new(PyTypeObject *type, PyObject *args, PyObject *kwds) {
  (void)kwds;
  PyObject *fo, *ho, *co, *io, *oco, *oso, *owner;
  int H, prev, drift;
  double dt;
  if (!PyArg_ParseTuple(args, "OOiiidOOOOO", &fo, &ho, &H, &prev, &drift, &dt, &co, &io, &oco, &oso, &owner))
    return NULL;
  int d_in = (prev ? 9 : 6) + 5 * H;
  if (H < 1 || d_in > MAX_IN) {
    PyErr_Format(PyExc_ValueError, "Step: horizon %d out of range (1 .. %d)", H, (MAX_IN - 9) / 5);
    return NULL;
  }
  void *fn = PyLong_AsVoidPtr(fo), *h = PyLong_AsVoidPtr(ho);
  if (PyErr_Occurred()) return NULL;
  if (!fn || !h) {
    PyErr_SetString(PyExc_ValueError, "Step: null kernel function or handle");
    return NULL;
  }
  Step *s = (Step *)type->tp_alloc(type, 0);
  if (!s) return NULL;
  s->vcall = step_vcall;
  s->fn = (one_fn)fn;
  s->h = h;
  s->H = H, s->prev = prev, s->drift = drift, s->dt = dt, s->d_in = d_in;
  if (co != Py_None) {
    s->center = copy_vec(co, d_in, "center");
    s->inv_scale = s->center ? copy_vec(io, d_in, "inv_scale") : NULL;
    if (!s->inv_scale) {
      Py_DECREF(s);
      return NULL;
    }
  }
  if (oco != Py_None) {
    s->o_center = copy_vec(oco, 3, "o_center");
    s->o_scale = s->o_center ? copy_vec(oso, 3, "o_scale") : NULL;
    if (!s->o_scale) {
      Py_DECREF(s);
      return NULL;
    }
  }
  Py_INCREF(owner);
  s->owner = owner;
  return (PyObject *)s;
}

static void step_dealloc(PyObject *self) {
  Step *s = (Step *)self;
  PyMem_Free(s->center);
  PyMem_Free(s->inv_scale);
  PyMem_Free(s->o_center);
  PyMem_Free(s->o_scale);
  Py_XDECREF(s->owner);
  Py_TYPE(self)->tp_free(self);
}

static PyTypeObject StepType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "moth_policy_step.Step",
    .tp_basicsize = sizeof(Step),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_VECTORCALL,
    .tp_doc = "s(x, goal, w, u) -> int: one stroke of the policy controller, one C call",
    .tp_new = step_new,
    .tp_dealloc = step_dealloc,
    .tp_call = PyVectorcall_Call,
    .tp_vectorcall_offset = offsetof(Step, vcall),
};

static struct PyModuleDef mod = {PyModuleDef_HEAD_INIT, "moth_policy_step", NULL, -1, NULL, NULL, NULL, NULL, NULL};
PyMODINIT_FUNC PyInit_moth_policy_step(void) {
  if (PyType_Ready(&StepType) < 0) return NULL;
  PyObject *m = PyModule_Create(&mod);
  if (!m) return NULL;
  Py_INCREF(&StepType);
  if (PyModule_AddObject(m, "Step", (PyObject *)&StepType) < 0) {
    Py_DECREF(&StepType);
    Py_DECREF(m);
    return NULL;
  }
  return m;
}
