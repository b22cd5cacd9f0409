/* The FMI 2.0 co-simulation interface of a native jaxacc FMU (`jaxacc export-fmu --native`,
   docs/system.md "The native FMU"). `jaxacc.apps.fmu_native` writes this file after the
   generated step (`jx_advance`, `jx_initial`) and the #defines it uses:

     JX_N            states of the step (the scaled state of `jaxacc.apps.fmu.Stepper`)
     JX_NOUT         values of jx_advance's output: JX_N states, the OUTPUTS, the ok flag
     JX_NVARS        FMU variables (value references 0 and 1 the inputs, then the outputs)
     JX_SLOTS        for each value reference from 2 on, its index in the OUTPUTS
     JX_U0, JX_TAMB0 the inputs' start values; JX_INTERNAL_STEP the longest internal step [s]
     JX_GUID         the modelDescription's guid

   One doStep is one call of jx_advance with the inputs held (as `Stepper.step`); the outputs
   come from the last step while the inputs are unchanged, else from a call with dt = 0 (as
   `Stepper.output_values`). A failed step (Newton divergence, non-finite state, cavitation)
   returns fmi2Discard (FMI 2.0's status for a step not completed: the master may go on, e.g.
   with other inputs or a shorter step) and keeps the state at the step's start;
   fmi2GetRealStatus(fmi2LastSuccessfulTime) gives that time. A negative step size, or one of
   more than 2^31 - 1 internal steps, is fmi2Error. */

#include <stdio.h>
#include <stdlib.h>

typedef void *fmi2Component;
typedef void *fmi2ComponentEnvironment;
typedef void *fmi2FMUstate;
typedef unsigned int fmi2ValueReference;
typedef double fmi2Real;
typedef int fmi2Integer;
typedef int fmi2Boolean;
typedef char fmi2Char;
typedef const fmi2Char *fmi2String;
typedef char fmi2Byte;
typedef enum { fmi2OK, fmi2Warning, fmi2Discard, fmi2Error, fmi2Fatal, fmi2Pending } fmi2Status;
typedef enum { fmi2ModelExchange, fmi2CoSimulation } fmi2Type;
typedef enum { fmi2DoStepStatus, fmi2PendingStatus, fmi2LastSuccessfulTime, fmi2Terminated } fmi2StatusKind;
typedef void (*fmi2CallbackLogger)(fmi2ComponentEnvironment, fmi2String, fmi2Status, fmi2String, fmi2String, ...);
typedef struct {
    fmi2CallbackLogger logger;
    void *(*allocateMemory)(size_t, size_t);
    void (*freeMemory)(void *);
    void (*stepFinished)(fmi2ComponentEnvironment, fmi2Status);
    fmi2ComponentEnvironment componentEnvironment;
} fmi2CallbackFunctions;

#if defined(_WIN32)
#define JX_EXPORT __declspec(dllexport)
#else
#define JX_EXPORT __attribute__((visibility("default")))
#endif

static const int jx_slots[JX_NVARS - 2] = JX_SLOTS;

typedef struct {
    double y[JX_N];     /* the scaled state at `time` */
    double time, u, t_amb;
    double out[JX_NOUT - JX_N - 1]; /* the OUTPUTS at the state, for out_u and out_t_amb */
    double out_u, out_t_amb;
    int out_valid;
    int logging_on; /* fmi2Instantiate's loggingOn: discarded steps are logged only then */
    double last_dt, substeps;
    char *name;
    fmi2CallbackFunctions cb;
} Instance;

static void jx_log(Instance *c, fmi2Status status, const char *msg) {
    const char *category = status == fmi2Discard ? "logStatusDiscard" : "logStatusError";
    if (status == fmi2Discard && !c->logging_on) return;
    if (c->cb.logger) c->cb.logger(c->cb.componentEnvironment, c->name, status, category, "%s", msg);
}

static void jx_reset(Instance *c) {
    double in[2] = {c->u, c->t_amb};
    jx_initial(in, c->y);
    c->out_valid = 0;
}

static int jx_call(Instance *c, double t, double dt, double substeps, double *res) {
    double in[JX_N + 5];
    memcpy(in, c->y, sizeof c->y);
    in[JX_N] = t;
    in[JX_N + 1] = dt;
    in[JX_N + 2] = c->u;
    in[JX_N + 3] = c->t_amb;
    in[JX_N + 4] = substeps;
    jx_advance(in, res);
    return res[JX_NOUT - 1] != 0.0;
}

JX_EXPORT const char *fmi2GetTypesPlatform(void) { return "default"; }
JX_EXPORT const char *fmi2GetVersion(void) { return "2.0"; }

JX_EXPORT fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                                        fmi2String resources, const fmi2CallbackFunctions *cb,
                                        fmi2Boolean visible, fmi2Boolean loggingOn) {
    (void)resources, (void)visible;
    if (type != fmi2CoSimulation || (guid && strcmp(guid, JX_GUID) != 0)) {
        if (cb && cb->logger)
            cb->logger(cb->componentEnvironment, name, fmi2Error, "logStatusError",
                       type != fmi2CoSimulation ? "this FMU is for co-simulation only"
                                                : "guid does not match the FMU's");
        return NULL;
    }
    Instance *c = calloc(1, sizeof *c);
    if (!c) return NULL;
    size_t len = name ? strlen(name) : 0;
    c->name = malloc(len + 1);
    if (!c->name) { free(c); return NULL; }
    memcpy(c->name, name ? name : "", len), c->name[len] = 0;
    if (cb) c->cb = *cb;
    c->u = JX_U0;
    c->t_amb = JX_TAMB0;
    c->last_dt = NAN; /* no step size seen yet */
    c->logging_on = loggingOn;
    jx_reset(c);
    return c;
}

JX_EXPORT void fmi2FreeInstance(fmi2Component c) {
    if (!c) return;
    free(((Instance *)c)->name);
    free(c);
}

JX_EXPORT fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n, const fmi2String cat[]) {
    (void)n, (void)cat;
    ((Instance *)c)->logging_on = on;
    return fmi2OK;
}

JX_EXPORT fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tolDefined, fmi2Real tol,
                                         fmi2Real start, fmi2Boolean stopDefined, fmi2Real stop) {
    (void)tolDefined, (void)tol, (void)stopDefined, (void)stop;
    ((Instance *)c)->time = start;
    return fmi2OK;
}

JX_EXPORT fmi2Status fmi2EnterInitializationMode(fmi2Component c) { (void)c; return fmi2OK; }

/* The initial state follows from the inputs the master has set by now (docs/model.md). */
JX_EXPORT fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    jx_reset((Instance *)c);
    return fmi2OK;
}

JX_EXPORT fmi2Status fmi2Terminate(fmi2Component c) { (void)c; return fmi2OK; }

JX_EXPORT fmi2Status fmi2Reset(fmi2Component c) {
    Instance *s = (Instance *)c;
    s->u = JX_U0;
    s->t_amb = JX_TAMB0;
    s->time = 0.0;
    s->last_dt = NAN;
    jx_reset(s);
    return fmi2OK;
}

JX_EXPORT fmi2Status fmi2SetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Real value[]) {
    Instance *s = (Instance *)c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] == 0) s->u = value[i];
        else if (vr[i] == 1) s->t_amb = value[i];
        else { jx_log(s, fmi2Error, "only the inputs (value references 0 and 1) can be set"); return fmi2Error; }
    }
    return fmi2OK;
}

JX_EXPORT fmi2Status fmi2GetReal(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Real value[]) {
    Instance *s = (Instance *)c;
    for (size_t i = 0; i < n; i++) {
        if (vr[i] >= JX_NVARS) { jx_log(s, fmi2Error, "unknown value reference"); return fmi2Error; }
        if (vr[i] < 2) { value[i] = vr[i] == 0 ? s->u : s->t_amb; continue; }
        if (!s->out_valid || s->out_u != s->u || s->out_t_amb != s->t_amb) {
            double res[JX_NOUT];
            jx_call(s, s->time, 0.0, 1.0, res);
            memcpy(s->out, res + JX_N, sizeof s->out);
            s->out_u = s->u, s->out_t_amb = s->t_amb, s->out_valid = 1;
        }
        value[i] = s->out[jx_slots[vr[i] - 2]];
    }
    return fmi2OK;
}

JX_EXPORT fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean noSetPrior) {
    (void)noSetPrior;
    Instance *s = (Instance *)c;
    if (h != s->last_dt) { /* the internal steps of this step size, worked out once */
        double k = ceil(h / JX_INTERNAL_STEP - 1e-9);
        if (!(h >= 0.0) || k > 2147483647.0) {
            jx_log(s, fmi2Error, "doStep: the step size must be >= 0 and under 2^31 internal steps");
            return fmi2Error;
        }
        s->last_dt = h, s->substeps = k < 1.0 ? 1.0 : k;
    }
    double res[JX_NOUT];
    if (!jx_call(s, t, h, s->substeps, res)) {
        char msg[160];
        snprintf(msg, sizeof msg, "the step from t = %.9g s failed (Newton divergence, non-finite "
                 "state or cavitation); the state is kept at t", t);
        jx_log(s, fmi2Discard, msg);
        s->out_valid = 0;
        return fmi2Discard;
    }
    memcpy(s->y, res, sizeof s->y);
    memcpy(s->out, res + JX_N, sizeof s->out);
    s->out_u = s->u, s->out_t_amb = s->t_amb, s->out_valid = 1;
    s->time = t + h;
    return fmi2OK;
}

/* The rest of FMI 2.0: no integer, boolean or string variables, no FMU state, no derivatives. */
JX_EXPORT fmi2Status fmi2GetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Integer v[]) { (void)c, (void)vr, (void)v; return n ? fmi2Error : fmi2OK; }
JX_EXPORT fmi2Status fmi2GetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2Boolean v[]) { (void)c, (void)vr, (void)v; return n ? fmi2Error : fmi2OK; }
JX_EXPORT fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, fmi2String v[]) { (void)c, (void)vr, (void)v; return n ? fmi2Error : fmi2OK; }
JX_EXPORT fmi2Status fmi2SetInteger(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer v[]) { (void)c, (void)vr, (void)v; return n ? fmi2Error : fmi2OK; }
JX_EXPORT fmi2Status fmi2SetBoolean(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Boolean v[]) { (void)c, (void)vr, (void)v; return n ? fmi2Error : fmi2OK; }
JX_EXPORT fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2String v[]) { (void)c, (void)vr, (void)v; return n ? fmi2Error : fmi2OK; }
JX_EXPORT fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *st) { (void)c, (void)st; return fmi2Error; }
JX_EXPORT fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate st) { (void)c, (void)st; return fmi2Error; }
JX_EXPORT fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *st) { (void)c, (void)st; return fmi2Error; }
JX_EXPORT fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate st, size_t *n) { (void)c, (void)st, (void)n; return fmi2Error; }
JX_EXPORT fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate st, fmi2Byte b[], size_t n) { (void)c, (void)st, (void)b, (void)n; return fmi2Error; }
JX_EXPORT fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte b[], size_t n, fmi2FMUstate *st) { (void)c, (void)b, (void)n, (void)st; return fmi2Error; }
JX_EXPORT fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[], size_t nu, const fmi2ValueReference z[], size_t nz, const fmi2Real dv[], fmi2Real df[]) { (void)c, (void)u, (void)nu, (void)z, (void)nz, (void)dv, (void)df; return fmi2Error; }
JX_EXPORT fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], const fmi2Real v[]) { (void)c, (void)vr, (void)o, (void)v; return n ? fmi2Error : fmi2OK; }
JX_EXPORT fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[], size_t n, const fmi2Integer o[], fmi2Real v[]) { (void)c, (void)vr, (void)o, (void)v; return n ? fmi2Error : fmi2OK; }
JX_EXPORT fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }
JX_EXPORT fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind k, fmi2Status *v) { (void)c, (void)k, (void)v; return fmi2Discard; }
JX_EXPORT fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind k, fmi2Real *v) {
    if (k != fmi2LastSuccessfulTime) return fmi2Discard;
    *v = ((Instance *)c)->time;
    return fmi2OK;
}
JX_EXPORT fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind k, fmi2Integer *v) { (void)c, (void)k, (void)v; return fmi2Discard; }
JX_EXPORT fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind k, fmi2Boolean *v) { (void)c, (void)k, (void)v; return fmi2Discard; }
JX_EXPORT fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind k, fmi2String *v) { (void)c, (void)k, (void)v; return fmi2Discard; }
