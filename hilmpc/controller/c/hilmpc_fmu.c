/* The generated controller as an FMI 2.0 co-simulation FMU (`hilmpc codegen --fmu`).
 *
 * One instance holds one controller (hilmpc.h) and its run-time parameters. Variables
 * (fmu/hilmpc_fmu_variables.h, generated with modelDescription.xml from one table):
 * inputs the sample time t_sample [s], the interface efforts and top speeds per channel
 * and the rock load cell's readings; outputs the commands, predicted cut speeds and
 * desired efforts, the identified bit-rock law, hilmpc_step's status and the counters;
 * parameters (fixed, set before initialisation) the drive limits and the monitor's
 * thresholds. fmi2ExitInitializationMode runs hilmpc_init with them (a refusal is an
 * error, logged with hilmpc_strerror). fmi2DoStep(t, h) is one control period:
 * hilmpc_set_loads and hilmpc_step at t_k = t with the inputs set; h must be the control
 * period (the functions were discretised at it). The FMU state (fmi2GetFMUstate) is a
 * copy of the instance. No allocation in fmi2DoStep. */
#include <math.h>
#include <stdio.h>
#include <string.h>

#include "fmi2Functions.h"
#include "hilmpc.h"

typedef struct {
    hilmpc_controller ctl;
    hilmpc_params params;
    fmi2Integer max_gap; /* params.max_gap as the FMU's Integer */
    /* inputs */
    double t_sample, efforts[HILMPC_NC], speeds[HILMPC_NC];
    double loads[HILMPC_NL > 0 ? HILMPC_NL : 1];
    /* outputs */
    double command[HILMPC_NC], speed_hat[HILMPC_NC], effort_des[HILMPC_NC], law[3];
    fmi2Integer status, faults, qp_calls, breakaways;
    fmi2Boolean safe_mode;
    int initialized; /* after fmi2ExitInitializationMode */
    fmi2CallbackFunctions cb;
    char name[64];
} hilmpc_fmu;

/* real_ref, integer_ref, boolean_ref: the variable of a value reference and whether it
 * may be set now (inputs always, parameters until initialised, outputs never) */
#include "hilmpc_fmu_variables.h"

static void say(hilmpc_fmu *f, fmi2Status status, const char *message) {
    if (f && f->cb.logger)
        f->cb.logger(f->cb.componentEnvironment, f->name, status,
                     status == fmi2OK ? "info" : "error", "%s", message);
}

static void start_values(hilmpc_fmu *f) {
    memset(&f->ctl, 0, sizeof f->ctl);
    f->params = hilmpc_default_params;
    f->max_gap = (fmi2Integer)hilmpc_default_params.max_gap;
    f->t_sample = 0.0;
    memset(f->efforts, 0, sizeof f->efforts);
    memset(f->speeds, 0, sizeof f->speeds);
    memset(f->loads, 0, sizeof f->loads);
    memset(f->command, 0, sizeof f->command);
    memset(f->speed_hat, 0, sizeof f->speed_hat);
    memset(f->effort_des, 0, sizeof f->effort_des);
    memcpy(f->law, hilmpc_default_params.law0, sizeof f->law);
    f->status = f->faults = f->qp_calls = f->breakaways = 0;
    f->safe_mode = fmi2False;
    f->initialized = 0;
}

const char *fmi2GetTypesPlatform(void) { return fmi2TypesPlatform; }
const char *fmi2GetVersion(void) { return fmi2Version; }

fmi2Status fmi2SetDebugLogging(fmi2Component c, fmi2Boolean on, size_t n,
                               const fmi2String categories[]) {
    (void)c; (void)on; (void)n; (void)categories;
    return fmi2OK;
}

fmi2Component fmi2Instantiate(fmi2String name, fmi2Type type, fmi2String guid,
                              fmi2String resources, const fmi2CallbackFunctions *cb,
                              fmi2Boolean visible, fmi2Boolean logging) {
    (void)resources; (void)visible; (void)logging;
    if (!cb || !cb->allocateMemory || !cb->freeMemory) return NULL;
    if (type != fmi2CoSimulation || !guid || strcmp(guid, HILMPC_FMU_GUID) != 0) {
        if (cb->logger)
            cb->logger(cb->componentEnvironment, name ? name : "?", fmi2Error, "error",
                       type != fmi2CoSimulation ? "only co-simulation is supported"
                                                : "the GUID is not this FMU's");
        return NULL;
    }
    hilmpc_fmu *f = cb->allocateMemory(1, sizeof(hilmpc_fmu));
    if (!f) return NULL;
    f->cb = *cb;
    snprintf(f->name, sizeof f->name, "%s", name ? name : "hilmpc");
    start_values(f);
    return f;
}

void fmi2FreeInstance(fmi2Component c) {
    hilmpc_fmu *f = c;
    if (f) f->cb.freeMemory(f);
}

fmi2Status fmi2SetupExperiment(fmi2Component c, fmi2Boolean tol_defined, fmi2Real tol,
                               fmi2Real start, fmi2Boolean stop_defined, fmi2Real stop) {
    (void)tol_defined; (void)tol; (void)stop_defined; (void)stop;
    if (!c) return fmi2Error;
    if (start != 0.0) {
        say(c, fmi2Error, "the controller's clock starts at t = 0");
        return fmi2Error;
    }
    return fmi2OK;
}

fmi2Status fmi2EnterInitializationMode(fmi2Component c) { return c ? fmi2OK : fmi2Error; }

fmi2Status fmi2ExitInitializationMode(fmi2Component c) {
    hilmpc_fmu *f = c;
    if (!f) return fmi2Error;
    f->params.max_gap = f->max_gap;
    int code = hilmpc_init(&f->ctl, &f->params);
    if (code != 0) {
        say(f, fmi2Error, hilmpc_strerror(code));
        return fmi2Error;
    }
    f->initialized = 1;
    return fmi2OK;
}

fmi2Status fmi2Terminate(fmi2Component c) { return c ? fmi2OK : fmi2Error; }

fmi2Status fmi2Reset(fmi2Component c) {
    if (!c) return fmi2Error;
    start_values(c);
    return fmi2OK;
}

/* fmi2Get<T> and fmi2Set<T> of one FMI type: through <ref>, the instance field of each
 * value reference (a setter only where the variable may be set now). */
#define GETTER(NAME, TYPE, REF)                                                        \
    fmi2Status NAME(fmi2Component c, const fmi2ValueReference vr[], size_t n,         \
                    TYPE value[]) {                                                     \
        hilmpc_fmu *f = c;                                                              \
        if (!f || (n && (!vr || !value))) return fmi2Error;                             \
        for (size_t i = 0; i < n; ++i) {                                                \
            TYPE *v = REF(f, vr[i], NULL);                                              \
            if (!v) return fmi2Error;                                                   \
            value[i] = *v;                                                              \
        }                                                                               \
        return fmi2OK;                                                                  \
    }
#define SETTER(NAME, TYPE, REF, CONVERT)                                               \
    fmi2Status NAME(fmi2Component c, const fmi2ValueReference vr[], size_t n,         \
                    const TYPE value[]) {                                               \
        hilmpc_fmu *f = c;                                                              \
        if (!f || (n && (!vr || !value))) return fmi2Error;                             \
        for (size_t i = 0; i < n; ++i) {                                                \
            int settable = 0;                                                           \
            TYPE *v = REF(f, vr[i], &settable);                                         \
            if (!v || !settable) {                                                      \
                say(f, fmi2Error, v ? "this variable cannot be set now"                 \
                                    : "no such variable");                              \
                return fmi2Error;                                                       \
            }                                                                           \
            *v = CONVERT(value[i]);                                                     \
        }                                                                               \
        return fmi2OK;                                                                  \
    }
#define AS_IS(x) (x)
#define AS_BOOLEAN(x) ((x) ? fmi2True : fmi2False)

GETTER(fmi2GetReal, fmi2Real, real_ref)
GETTER(fmi2GetInteger, fmi2Integer, integer_ref)
GETTER(fmi2GetBoolean, fmi2Boolean, boolean_ref)
SETTER(fmi2SetReal, fmi2Real, real_ref, AS_IS)
SETTER(fmi2SetInteger, fmi2Integer, integer_ref, AS_IS)
SETTER(fmi2SetBoolean, fmi2Boolean, boolean_ref, AS_BOOLEAN)

fmi2Status fmi2GetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         fmi2String value[]) {
    (void)vr; (void)value;
    return c && n == 0 ? fmi2OK : fmi2Error;
}

fmi2Status fmi2SetString(fmi2Component c, const fmi2ValueReference vr[], size_t n,
                         const fmi2String value[]) {
    (void)vr; (void)value;
    return c && n == 0 ? fmi2OK : fmi2Error;
}

/* The FMU state: a copy of the instance (the controller struct holds no pointer that a
 * copy would share: its work pointers are set before each use). */
fmi2Status fmi2GetFMUstate(fmi2Component c, fmi2FMUstate *state) {
    hilmpc_fmu *f = c;
    if (!f || !state) return fmi2Error;
    if (!*state) *state = f->cb.allocateMemory(1, sizeof(hilmpc_fmu));
    if (!*state) return fmi2Error;
    memcpy(*state, f, sizeof *f);
    return fmi2OK;
}

fmi2Status fmi2SetFMUstate(fmi2Component c, fmi2FMUstate state) {
    hilmpc_fmu *f = c;
    if (!f || !state) return fmi2Error;
    fmi2CallbackFunctions cb = f->cb;
    memcpy(f, state, sizeof *f);
    f->cb = cb;
    return fmi2OK;
}

fmi2Status fmi2FreeFMUstate(fmi2Component c, fmi2FMUstate *state) {
    hilmpc_fmu *f = c;
    if (!f || !state) return fmi2Error;
    if (*state) f->cb.freeMemory(*state);
    *state = NULL;
    return fmi2OK;
}

fmi2Status fmi2SerializedFMUstateSize(fmi2Component c, fmi2FMUstate state, size_t *size) {
    (void)state; (void)size;
    say(c, fmi2Error, "serialising the FMU state is not supported");
    return fmi2Error;
}

fmi2Status fmi2SerializeFMUstate(fmi2Component c, fmi2FMUstate state, fmi2Byte bytes[],
                                 size_t size) {
    (void)state; (void)bytes; (void)size;
    say(c, fmi2Error, "serialising the FMU state is not supported");
    return fmi2Error;
}

fmi2Status fmi2DeSerializeFMUstate(fmi2Component c, const fmi2Byte bytes[], size_t size,
                                   fmi2FMUstate *state) {
    (void)bytes; (void)size; (void)state;
    say(c, fmi2Error, "serialising the FMU state is not supported");
    return fmi2Error;
}

fmi2Status fmi2GetDirectionalDerivative(fmi2Component c, const fmi2ValueReference u[],
                                        size_t nu, const fmi2ValueReference z[], size_t nz,
                                        const fmi2Real du[], fmi2Real dz[]) {
    (void)u; (void)nu; (void)z; (void)nz; (void)du; (void)dz;
    say(c, fmi2Error, "directional derivatives are not provided");
    return fmi2Error;
}

fmi2Status fmi2SetRealInputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                       size_t n, const fmi2Integer order[],
                                       const fmi2Real value[]) {
    (void)vr; (void)n; (void)order; (void)value;
    say(c, fmi2Error, "input derivatives are not used (a sampled controller)");
    return fmi2Error;
}

fmi2Status fmi2GetRealOutputDerivatives(fmi2Component c, const fmi2ValueReference vr[],
                                        size_t n, const fmi2Integer order[],
                                        fmi2Real value[]) {
    (void)vr; (void)n; (void)order; (void)value;
    say(c, fmi2Error, "output derivatives are not provided (a sampled controller)");
    return fmi2Error;
}

fmi2Status fmi2DoStep(fmi2Component c, fmi2Real t, fmi2Real h, fmi2Boolean no_prior) {
    hilmpc_fmu *f = c;
    (void)no_prior;
    if (!f || !f->initialized) {
        say(f, fmi2Error, "fmi2DoStep before fmi2ExitInitializationMode");
        return fmi2Error;
    }
    if (!(fabs(h - f->params.Tc) <= 1e-9 * f->params.Tc)) {
        say(f, fmi2Error, "the communication step must be the control period");
        return fmi2Error;
    }
    if (HILMPC_NL > 0) hilmpc_set_loads(&f->ctl, f->loads);
    f->status = hilmpc_step(&f->ctl, t, f->t_sample, f->efforts, f->speeds, f->command,
                            f->speed_hat, f->effort_des);
    f->faults = (fmi2Integer)hilmpc_faults(&f->ctl);
    f->qp_calls = (fmi2Integer)hilmpc_qp_calls(&f->ctl);
    f->safe_mode = hilmpc_in_safe_mode(&f->ctl) ? fmi2True : fmi2False;
    f->breakaways = (fmi2Integer)hilmpc_identified(&f->ctl, f->law);
    return fmi2OK;
}

fmi2Status fmi2CancelStep(fmi2Component c) { (void)c; return fmi2Error; }

fmi2Status fmi2GetStatus(fmi2Component c, const fmi2StatusKind s, fmi2Status *value) {
    (void)c; (void)s; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetRealStatus(fmi2Component c, const fmi2StatusKind s, fmi2Real *value) {
    (void)c; (void)s; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetIntegerStatus(fmi2Component c, const fmi2StatusKind s,
                                fmi2Integer *value) {
    (void)c; (void)s; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetBooleanStatus(fmi2Component c, const fmi2StatusKind s,
                                fmi2Boolean *value) {
    (void)c; (void)s; (void)value;
    return fmi2Discard;
}

fmi2Status fmi2GetStringStatus(fmi2Component c, const fmi2StatusKind s, fmi2String *value) {
    (void)c; (void)s; (void)value;
    return fmi2Discard;
}
