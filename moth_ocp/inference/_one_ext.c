/* A tiny CPython extension: one call of a compiled single-query kernel (``one_forward`` of
   _kernels.c) on buffers, without ctypes' argument conversion.  Built by _blocked.py.
   call(fn, handle, x, y, d_in, d_out): fn/handle are addresses (int); x a C-contiguous float64
   buffer of d_in values, y a writable one of d_out values. */
#define PY_SSIZE_T_CLEAN
#include <Python.h>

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
  Py_buffer bx, by;
  if (get(args[2], &bx, 0, d_in, "a single query") < 0) return NULL;
  if (get(args[3], &by, 1, d_out, "the output") < 0) { PyBuffer_Release(&bx); return NULL; }
  int rc = fn(h, (const double *)bx.buf, (double *)by.buf);
  double bad = rc > 0 ? ((const double *)bx.buf)[rc - 1] : 0.0;
  PyBuffer_Release(&bx);
  PyBuffer_Release(&by);
  if (rc < 0) return PyErr_NoMemory();
  if (rc) {
    PyObject *v = PyFloat_FromDouble(bad);
    PyErr_Format(PyExc_ValueError, "input %d is not finite (%R)", rc - 1, v);
    Py_XDECREF(v);
    return NULL;
  }
  Py_RETURN_NONE;
}

static PyMethodDef methods[] = {{"call", (PyCFunction)(void (*)(void))call, METH_FASTCALL, "one query"},
                                {NULL, NULL, 0, NULL}};
static struct PyModuleDef mod = {PyModuleDef_HEAD_INIT, "moth_one_ext", NULL, -1, methods, NULL, NULL, NULL, NULL};
PyMODINIT_FUNC PyInit_moth_one_ext(void) { return PyModule_Create(&mod); }
