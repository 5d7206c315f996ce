/* A tiny CPython extension: one call of a compiled single-query kernel (``one_forward`` of
   _kernels.c) on buffers, without ctypes' argument conversion.  Built by _blocked.py.

   call(fn, handle, x, y, d_in, d_out): fn/handle are addresses (int); x a C-contiguous float64
   buffer of d_in values, y a writable one of d_out values.

   Query(fn, handle, d_in, d_out, owner, empty): a callable q(x[, out]) bound to one kernel (vectorcall:
   no argument tuple, no per-call parsing of fn/handle): writes the d_out outputs into `out` (a
   writable float64 buffer) and returns it, or into a new array `empty(d_out)` when out is omitted.
   `owner` is kept alive as long as q (it owns the handle). */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <structmember.h>

typedef int (*one_fn)(void *, const double *, double *);

static int get(PyObject *o, Py_buffer *b, int writable, Py_ssize_t n, const char *what) {
  if (PyObject_GetBuffer(o, b, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | (writable ? PyBUF_WRITABLE : 0)) < 0)
    return -1;
  if (b->len != n * (Py_ssize_t)sizeof(double) || b->itemsize != 8 || (b->format && strcmp(b->format, "d"))) {
    PyBuffer_Release(b);
    PyErr_Format(PyExc_TypeError, "%s must be %zd float64 values", what, n);
    return -1;
  }
  return 0;
}

/* run fn on the buffers x (d_in) and y (d_out); 0, or -1 with an exception set */
static int run(one_fn fn, void *h, PyObject *xo, PyObject *yo, Py_ssize_t d_in, Py_ssize_t d_out) {
  Py_buffer bx, by;
  if (get(xo, &bx, 0, d_in, "a single query") < 0) return -1;
  if (get(yo, &by, 1, d_out, "the output") < 0) {
    PyBuffer_Release(&bx);
    return -1;
  }
  int rc = fn(h, (const double *)bx.buf, (double *)by.buf);
  double bad = rc > 0 ? ((const double *)bx.buf)[rc - 1] : 0.0;
  PyBuffer_Release(&bx);
  PyBuffer_Release(&by);
  if (rc < 0) {
    PyErr_NoMemory();
    return -1;
  }
  if (rc) {
    PyObject *v = PyFloat_FromDouble(bad);
    PyErr_Format(PyExc_ValueError, "input %d is not finite (%R)", rc - 1, v);
    Py_XDECREF(v);
    return -1;
  }
  return 0;
}

static PyObject *call(PyObject *self, PyObject *const *args, Py_ssize_t nargs) {
  (void)self;
  if (nargs != 6) {
    PyErr_SetString(PyExc_TypeError, "call(fn, handle, x, y, d_in, d_out)");
    return NULL;
  }
  one_fn fn = (one_fn)PyLong_AsVoidPtr(args[0]);
  void *h = PyLong_AsVoidPtr(args[1]);
  Py_ssize_t d_in = PyLong_AsSsize_t(args[4]), d_out = PyLong_AsSsize_t(args[5]);
  if (PyErr_Occurred()) return NULL;
  if (run(fn, h, args[2], args[3], d_in, d_out) < 0) return NULL;
  Py_RETURN_NONE;
}

typedef struct {
  PyObject_HEAD
  vectorcallfunc vcall;
  one_fn fn;
  void *h;
  Py_ssize_t d_in, d_out;
  PyObject *owner, *empty, *n_out;
} Query;

static PyObject *query_vcall(PyObject *self, PyObject *const *args, size_t nargsf, PyObject *kw) {
  Query *q = (Query *)self;
  Py_ssize_t nargs = PyVectorcall_NARGS(nargsf);
  if (kw && PyTuple_GET_SIZE(kw)) {
    PyErr_SetString(PyExc_TypeError, "a single-query function takes positional arguments: q(x[, out])");
    return NULL;
  }
  if (nargs < 1 || nargs > 2) {
    PyErr_Format(PyExc_TypeError, "q(x[, out]) takes 1 or 2 arguments, got %zd", nargs);
    return NULL;
  }
  PyObject *y;
  if (nargs == 2) {
    y = args[1];
    Py_INCREF(y);
  } else {
    y = PyObject_CallOneArg(q->empty, q->n_out);
    if (!y) return NULL;
  }
  if (run(q->fn, q->h, args[0], y, q->d_in, q->d_out) < 0) {
    Py_DECREF(y);
    return NULL;
  }
  return y;
}

static PyObject *query_new(PyTypeObject *type, PyObject *args, PyObject *kwds) {
  (void)kwds;
  PyObject *fo, *ho, *owner, *empty;
  Py_ssize_t d_in, d_out;
  if (!PyArg_ParseTuple(args, "OOnnOO", &fo, &ho, &d_in, &d_out, &owner, &empty)) return NULL;
  if (d_in < 1 || d_out < 1) {
    PyErr_SetString(PyExc_ValueError, "Query: d_in and d_out must be >= 1");
    return NULL;
  }
  void *fn = PyLong_AsVoidPtr(fo), *h = PyLong_AsVoidPtr(ho);
  if (PyErr_Occurred()) return NULL;
  if (!fn || !h) {
    PyErr_SetString(PyExc_ValueError, "Query: null kernel function or handle");
    return NULL;
  }
  Query *q = (Query *)type->tp_alloc(type, 0);
  if (!q) return NULL;
  q->vcall = query_vcall;
  q->fn = (one_fn)fn;
  q->h = h;
  q->d_in = d_in;
  q->d_out = d_out;
  q->n_out = PyLong_FromSsize_t(d_out);
  if (!q->n_out) {
    Py_DECREF(q);
    return NULL;
  }
  Py_INCREF(owner);
  q->owner = owner;
  Py_INCREF(empty);
  q->empty = empty;
  return (PyObject *)q;
}

static void query_dealloc(PyObject *self) {
  Query *q = (Query *)self;
  Py_XDECREF(q->owner);
  Py_XDECREF(q->empty);
  Py_XDECREF(q->n_out);
  Py_TYPE(self)->tp_free(self);
}

static PyMemberDef query_members[] = {
    {"owner", T_OBJECT, offsetof(Query, owner), READONLY, "the kernel object that owns the handle"},
    {"d_in", T_PYSSIZET, offsetof(Query, d_in), READONLY, "inputs per query"},
    {"d_out", T_PYSSIZET, offsetof(Query, d_out), READONLY, "outputs per query"},
    {NULL, 0, 0, 0, NULL}};

static PyTypeObject QueryType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "moth_one_ext.Query",
    .tp_basicsize = sizeof(Query),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_VECTORCALL,
    .tp_doc = "q(x[, out]): one query x (d_in float64) -> out (d_out float64), one C call",
    .tp_new = query_new,
    .tp_dealloc = query_dealloc,
    .tp_call = PyVectorcall_Call,
    .tp_vectorcall_offset = offsetof(Query, vcall),
    .tp_members = query_members,
};

static PyMethodDef methods[] = {{"call", (PyCFunction)(void (*)(void))call, METH_FASTCALL, "one query"},
                                {NULL, NULL, 0, NULL}};
static struct PyModuleDef mod = {PyModuleDef_HEAD_INIT, "moth_one_ext", NULL, -1, methods, NULL, NULL, NULL, NULL};
PyMODINIT_FUNC PyInit_moth_one_ext(void) {
  if (PyType_Ready(&QueryType) < 0) return NULL;
  PyObject *m = PyModule_Create(&mod);
  if (!m) return NULL;
  Py_INCREF(&QueryType);
  if (PyModule_AddObject(m, "Query", (PyObject *)&QueryType) < 0) {
    Py_DECREF(&QueryType);
    Py_DECREF(m);
    return NULL;
  }
  return m;
}
