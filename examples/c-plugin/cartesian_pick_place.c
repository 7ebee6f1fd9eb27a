/*
 * cartesian_pick_place.c: a closed-loop Cartesian pick-and-place executor
 * in plain C (executor ABI version 2), with no dependency beyond libc/libm.
 *
 * Every step it reads the tool pose from robot_json (`end_effector`), and
 * answers one `end_effector_deltas` row (5 Hz) towards the current goal of
 * its state machine, or a `gripper` command:
 *
 *   above pick (approach_height_m over the grasp) -> descend to the grasp
 *   -> close -> lift 10 cm -> above place -> lower to the release height
 *   -> open -> retreat up -> done
 *
 * The release height is place z + (grasp z - support_z) + 1 cm: the pinch
 * point sits as far above the place surface as it sat above the support.
 *
 * Config: {} with optional keys "max_step_m" (translation per step, default
 * 0.02) and "approach_height_m" (default 0.08); unknown keys are refused.
 *
 * Conventions assumed (pvla_interface::EndEffectorDeltas and GraspPose):
 * - a row is [dx, dy, dz, droll, dpitch, dyaw, gripper] in the robot frame;
 *   droll/dpitch/dyaw are extrinsic about the robot frame's axes, so a pure
 *   yaw change is [0, 0, 0, 0, 0, dyaw, g]; gripper is 1 open, 0 closed;
 * - the world reports `end_effector` as the tool pose (WidowX top-down
 *   tool); the tool's y axis is the jaws' closing axis, so the tool's yaw is
 *   that of its rotated y axis v: yaw = atan2(-v.x, v.y), as a GraspPose's
 *   closing axis is (-sin yaw, cos yaw, 0). A parallel gripper is
 *   symmetric: yaw errors are taken modulo pi.
 *
 * Build:  cc -std=c11 -O2 -shared -fPIC -I crates/execution/include \
 *            examples/c-plugin/cartesian_pick_place.c -o libcartesian_pick_place.so -lm
 * Check:  pvla plugin check libcartesian_pick_place.so --config '{}'
 *
 * Strings returned are malloc'd, released by free_string. No global
 * mutable state: distinct handles may be used from different threads.
 */
#define _POSIX_C_SOURCE 200809L

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#include "pvla_executor.h"
#include "host_string.h"

#define PI 3.14159265358979323846
#define RATE_HZ 5.0
#define LIFT_M 0.10
#define RELEASE_CLEARANCE_M 0.01
#define POSITION_TOLERANCE_M 0.004
#define YAW_TOLERANCE_RAD 0.03
#define MAX_YAW_STEP_RAD 0.25

typedef enum Phase {
    ABOVE_PICK,
    DESCEND,
    CLOSE,
    LIFT,
    ABOVE_PLACE,
    LOWER,
    OPEN,
    RETREAT,
    FINISHED,
} Phase;

typedef struct Controller {
    double max_step_m;
    double approach_height_m;
    Phase phase;
} Controller;

/* ---- A strict JSON reader: what this plugin needs, and skipping the rest -- */

typedef struct Reader {
    const char *at;
    char error[200];
} Reader;

static void skip_space(Reader *r) {
    while (*r->at == ' ' || *r->at == '\t' || *r->at == '\n' || *r->at == '\r') r->at++;
}

static int fail(Reader *r, const char *what) {
    if (r->error[0] == '\0') {
        snprintf(r->error, sizeof r->error, "%s", what);
    }
    return 0;
}

static int expect(Reader *r, char c) {
    skip_space(r);
    if (*r->at != c) {
        char message[64];
        snprintf(message, sizeof message, "expected '%c'", c);
        return fail(r, message);
    }
    r->at++;
    return 1;
}

static int is_digit(char c) { return c >= '0' && c <= '9'; }

/* A JSON number (RFC 8259 grammar), finite. */
static int read_number(Reader *r, double *out) {
    skip_space(r);
    const char *start = r->at, *p = r->at;
    if (*p == '-') p++;
    if (*p == '0') {
        p++;
    } else if (is_digit(*p)) {
        while (is_digit(*p)) p++;
    } else {
        return fail(r, "expected a number");
    }
    if (*p == '.') {
        p++;
        if (!is_digit(*p)) return fail(r, "expected a digit after the decimal point");
        while (is_digit(*p)) p++;
    }
    if (*p == 'e' || *p == 'E') {
        p++;
        if (*p == '+' || *p == '-') p++;
        if (!is_digit(*p)) return fail(r, "expected a digit in the exponent");
        while (is_digit(*p)) p++;
    }
    char buffer[64];
    size_t length = (size_t)(p - start);
    if (length >= sizeof buffer) return fail(r, "number too long");
    memcpy(buffer, start, length);
    buffer[length] = '\0';
    double value = strtod(buffer, NULL);
    if (!isfinite(value)) return fail(r, "number out of the range of a double");
    *out = value;
    r->at = p;
    return 1;
}

/* A string; its content (escapes kept raw) is copied into key when key is not NULL. */
static int read_string(Reader *r, char *key, size_t capacity) {
    skip_space(r);
    if (*r->at != '"') return fail(r, "expected a string");
    r->at++;
    size_t n = 0;
    while (*r->at != '"') {
        unsigned char c = (unsigned char)*r->at;
        if (c == '\0') return fail(r, "unterminated string");
        if (c < 0x20) return fail(r, "control character in a string");
        if (c == '\\') {
            r->at++;
            if (*r->at == '\0') return fail(r, "unterminated string");
        }
        if (key != NULL) {
            if (n + 1 >= capacity) return fail(r, "key too long");
            key[n++] = *r->at;
        }
        r->at++;
    }
    r->at++;
    if (key != NULL) key[n] = '\0';
    return 1;
}

static int skip_value(Reader *r, int depth);

static int skip_container(Reader *r, char close, int is_object, int depth) {
    r->at++;
    skip_space(r);
    if (*r->at == close) {
        r->at++;
        return 1;
    }
    for (;;) {
        if (is_object && !(read_string(r, NULL, 0) && expect(r, ':'))) return 0;
        if (!skip_value(r, depth + 1)) return 0;
        skip_space(r);
        if (*r->at == ',') {
            r->at++;
            continue;
        }
        return expect(r, close);
    }
}

static int skip_value(Reader *r, int depth) {
    double ignored;
    if (depth > 64) return fail(r, "nested too deeply");
    skip_space(r);
    switch (*r->at) {
    case '{': return skip_container(r, '}', 1, depth);
    case '[': return skip_container(r, ']', 0, depth);
    case '"': return read_string(r, NULL, 0);
    case 't': if (strncmp(r->at, "true", 4) == 0) { r->at += 4; return 1; } break;
    case 'f': if (strncmp(r->at, "false", 5) == 0) { r->at += 5; return 1; } break;
    case 'n': if (strncmp(r->at, "null", 4) == 0) { r->at += 4; return 1; } break;
    default: return read_number(r, &ignored);
    }
    return fail(r, "expected a JSON value");
}

static int read_array(Reader *r, double *values, int count) {
    if (!expect(r, '[')) return 0;
    for (int i = 0; i < count; i++) {
        if (i > 0 && !expect(r, ',')) return 0;
        if (!read_number(r, &values[i])) return 0;
    }
    return expect(r, ']');
}

/* ---- Config ---------------------------------------------------------------- */

static int parse_config(const char *text, Controller *c, char *error, size_t capacity) {
    Reader r = {text, ""};
    c->max_step_m = 0.02;
    c->approach_height_m = 0.08;
    c->phase = ABOVE_PICK;
    int seen_step = 0, seen_height = 0;
    skip_space(&r);
    if (*r.at != '{') {
        snprintf(error, capacity, "expected a JSON object as the config");
        return 0;
    }
    r.at++;
    skip_space(&r);
    if (*r.at == '}') {
        r.at++;
    } else {
        for (;;) {
            char key[64];
            double value;
            if (!read_string(&r, key, sizeof key) || !expect(&r, ':')) break;
            int *seen = strcmp(key, "max_step_m") == 0          ? &seen_step
                        : strcmp(key, "approach_height_m") == 0 ? &seen_height
                                                                : NULL;
            if (seen == NULL) {
                snprintf(error, capacity, "unknown key `%.40s` (known: max_step_m, approach_height_m)", key);
                return 0;
            }
            if (*seen) {
                snprintf(error, capacity, "duplicate key `%s`", key);
                return 0;
            }
            *seen = 1;
            if (!read_number(&r, &value)) break;
            if (!(value > 0.0 && value <= 0.5)) {
                snprintf(error, capacity, "`%s` is %g, must be in (0, 0.5] metres", key, value);
                return 0;
            }
            *(seen == &seen_step ? &c->max_step_m : &c->approach_height_m) = value;
            skip_space(&r);
            if (*r.at == ',') {
                r.at++;
                continue;
            }
            if (*r.at == '}') {
                r.at++;
                break;
            }
            fail(&r, "expected ',' or '}'");
            break;
        }
    }
    if (r.error[0] != '\0') {
        snprintf(error, capacity, "config: %s at offset %ld", r.error, (long)(r.at - text));
        return 0;
    }
    skip_space(&r);
    if (*r.at != '\0') {
        snprintf(error, capacity, "config: unexpected text after the object at offset %ld", (long)(r.at - text));
        return 0;
    }
    return 1;
}

/* ---- Robot state ----------------------------------------------------------- */

/* Reads end_effector.position and .orientation_xyzw from RobotState JSON.
 * Returns 0 with r->error set when malformed, -1 when there is no end_effector. */
static int read_end_effector(const char *json, double position[3], double q[4], Reader *r) {
    r->at = json;
    r->error[0] = '\0';
    int found = 0;
    if (!expect(r, '{')) return 0;
    skip_space(r);
    if (*r->at == '}') return -1;
    for (;;) {
        char key[64];
        if (!read_string(r, key, sizeof key) || !expect(r, ':')) return 0;
        skip_space(r);
        if (strcmp(key, "end_effector") == 0 && *r->at == '{') {
            int have_p = 0, have_q = 0;
            r->at++;
            for (;;) {
                char field[64];
                if (!read_string(r, field, sizeof field) || !expect(r, ':')) return 0;
                if (strcmp(field, "position") == 0) {
                    if (!read_array(r, position, 3)) return 0;
                    have_p = 1;
                } else if (strcmp(field, "orientation_xyzw") == 0) {
                    if (!read_array(r, q, 4)) return 0;
                    have_q = 1;
                } else if (!skip_value(r, 1)) {
                    return 0;
                }
                skip_space(r);
                if (*r->at == ',') {
                    r->at++;
                    continue;
                }
                if (!expect(r, '}')) return 0;
                break;
            }
            if (!have_p || !have_q) return fail(r, "end_effector lacks position or orientation_xyzw");
            found = 1;
        } else if (!skip_value(r, 0)) {
            return 0;
        }
        skip_space(r);
        if (*r->at == ',') {
            r->at++;
            continue;
        }
        if (!expect(r, '}')) return 0;
        break;
    }
    return found ? 1 : -1;
}

/* Yaw of the tool: that of its y axis (the closing axis) rotated by q. */
static double tool_yaw(const double q[4]) {
    double x = q[0], y = q[1], z = q[2], w = q[3];
    /* Second column of the rotation matrix of q. */
    double vx = 2.0 * (x * y - w * z);
    double vy = 1.0 - 2.0 * (x * x + z * z);
    return atan2(-vx, vy);
}

/* a - b wrapped to (-pi/2, pi/2]: the jaws are symmetric. */
static double yaw_error(double a, double b) {
    double e = fmod(a - b, PI);
    if (e > PI / 2) e -= PI;
    if (e <= -PI / 2) e += PI;
    return e;
}

/* ---- Requests -------------------------------------------------------------- */

static char *refuse_target(const PvlaSlotTarget *t) {
    for (int i = 0; i < 3; i++) {
        if (!isfinite(t->position[i])) return format_string("slot `%s` position[%d] is %g", t->slot, i, t->position[i]);
    }
    for (int i = 0; i < 2; i++) {
        if (!isfinite(t->image_point[i]) || t->image_point[i] < 0.0 || t->image_point[i] > 1.0)
            return format_string("slot `%s` image_point[%d] is %g", t->slot, i, t->image_point[i]);
    }
    if (t->has_orientation > 1 || t->has_grasp > 1 || t->kind > PVLA_KIND_TRAJECTORY)
        return format_string("slot `%s` has an invalid flag or kind code", t->slot);
    for (int i = 0; t->has_orientation && i < 4; i++) {
        if (!isfinite(t->orientation_xyzw[i]))
            return format_string("slot `%s` orientation_xyzw[%d] is %g", t->slot, i, t->orientation_xyzw[i]);
    }
    if ((t->heatmap == NULL && (t->heatmap_height || t->heatmap_width)) || (t->trajectory == NULL && t->trajectory_len))
        return format_string("slot `%s` has a NULL heatmap or trajectory with a size", t->slot);
    for (size_t i = 0; t->heatmap != NULL && i < t->heatmap_height * t->heatmap_width; i++) {
        if (!isfinite(t->heatmap[i])) return format_string("slot `%s` heatmap value %zu is %g", t->slot, i, (double)t->heatmap[i]);
    }
    for (size_t i = 0; t->trajectory != NULL && i < 2 * t->trajectory_len; i++) {
        if (!isfinite(t->trajectory[i]))
            return format_string("slot `%s` trajectory[%zu][%zu] is %g", t->slot, i / 2, i % 2, t->trajectory[i]);
    }
    if (t->has_grasp) {
        const PvlaGraspPose *g = &t->grasp;
        const double f[] = {g->position[0],     g->position[1], g->position[2],    g->closing_axis[0],
                            g->closing_axis[1], g->closing_axis[2], g->yaw,        g->object_width_m,
                            g->opening_m,       g->support_z,   g->surface_z};
        for (size_t i = 0; i < sizeof f / sizeof f[0]; i++) {
            if (!isfinite(f[i])) return format_string("slot `%s` grasp field %zu is %g", t->slot, i, f[i]);
        }
    }
    return NULL;
}

static double seconds_now(void) {
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    return (double)now.tv_sec + (double)now.tv_nsec * 1e-9;
}

static int32_t cpp_create(const char *config_json, void **executor_out, char **error_out) {
    char error[300];
    Controller config;
    if (error_out == NULL) return PVLA_STATUS_INVALID_CONFIG;
    if (config_json == NULL || executor_out == NULL) {
        *error_out = format_string("create called with a NULL argument");
        return PVLA_STATUS_INVALID_CONFIG;
    }
    if (!parse_config(config_json, &config, error, sizeof error)) {
        *error_out = format_string("%s", error);
        return PVLA_STATUS_INVALID_CONFIG;
    }
    Controller *c = malloc(sizeof *c);
    if (c == NULL) {
        *error_out = format_string("out of memory");
        return PVLA_STATUS_INTERNAL;
    }
    *c = config;
    *executor_out = c;
    return PVLA_STATUS_OK;
}

static int32_t cpp_describe(void *executor, char **out) {
    (void)executor;
    *out = format_string("{\"name\":\"cartesian-pick-place-c\",\"version\":\"0.1.0\",\"schema_version\":2,"
                         "\"kind\":\"planner\",\"slots\":[{\"slot\":\"pick\",\"kind\":\"point\",\"grasp\":true},"
                         "{\"slot\":\"place\",\"kind\":\"point\"}],"
                         "\"commands\":[\"end_effector_deltas\",\"gripper\"],\"capabilities\":[]}");
    return PVLA_STATUS_OK;
}

static int32_t cpp_reset(void *executor, const char *episode_json, char **out) {
    Controller *c = executor;
    if (episode_json == NULL || episode_json[strspn(episode_json, " \t\r\n")] != '{') {
        *out = format_string("episode_json is not a JSON object");
        return PVLA_STATUS_INVALID_REQUEST;
    }
    c->phase = ABOVE_PICK;
    *out = format_string("{}");
    return PVLA_STATUS_OK;
}

static int32_t cpp_execute(void *executor, const PvlaExecuteRequest *request, char **out) {
    Controller *c = executor;
    double started = seconds_now();
    if (request == NULL || (request->targets == NULL && request->target_count != 0) || request->robot_json == NULL) {
        *out = format_string("the request, its targets or its robot_json is NULL");
        return PVLA_STATUS_INVALID_REQUEST;
    }
    const PvlaSlotTarget *pick = NULL, *place = NULL;
    for (size_t i = 0; i < request->target_count; i++) {
        const PvlaSlotTarget *t = &request->targets[i];
        if (t->slot == NULL) {
            *out = format_string("target %zu has a NULL slot name", i);
            return PVLA_STATUS_INVALID_REQUEST;
        }
        const PvlaSlotTarget **which = strcmp(t->slot, "pick") == 0 ? &pick : strcmp(t->slot, "place") == 0 ? &place : NULL;
        if (which == NULL || *which != NULL) {
            *out = format_string("%s slot `%.64s` (this executor consumes pick and place, once each)",
                                 which == NULL ? "unknown" : "duplicate", t->slot);
            return PVLA_STATUS_INVALID_REQUEST;
        }
        char *refusal = refuse_target(t);
        if (refusal != NULL) {
            *out = refusal;
            return PVLA_STATUS_INVALID_REQUEST;
        }
        *which = t;
    }
    if (pick == NULL || place == NULL || !pick->has_grasp) {
        *out = format_string(pick == NULL ? "the request has no `pick` target"
                             : place == NULL ? "the request has no `place` target"
                                             : "the `pick` target has no grasp");
        return PVLA_STATUS_INVALID_REQUEST;
    }
    double tool[3], q[4];
    Reader r;
    int read = read_end_effector(request->robot_json, tool, q, &r);
    if (read == 0) {
        *out = format_string("robot_json: %s at offset %ld", r.error, (long)(r.at - request->robot_json));
        return PVLA_STATUS_INVALID_REQUEST;
    }
    if (read < 0) {
        *out = format_string("robot_json has no end_effector; this executor moves the tool and needs its pose");
        return PVLA_STATUS_INVALID_REQUEST;
    }
    if (request->step == 0) c->phase = ABOVE_PICK;

    const PvlaGraspPose *g = &pick->grasp;
    double release_z = place->position[2] + (g->position[2] - g->support_z) + RELEASE_CLEARANCE_M;
    double yaw_now = tool_yaw(q);
    char row[400];
    for (;;) {
        double goal[3], gripper;
        switch (c->phase) {
        case ABOVE_PICK: goal[0] = g->position[0]; goal[1] = g->position[1]; goal[2] = g->position[2] + c->approach_height_m; gripper = 1.0; break;
        case DESCEND: goal[0] = g->position[0]; goal[1] = g->position[1]; goal[2] = g->position[2]; gripper = 1.0; break;
        case LIFT: goal[0] = g->position[0]; goal[1] = g->position[1]; goal[2] = g->position[2] + LIFT_M; gripper = 0.0; break;
        case ABOVE_PLACE: goal[0] = place->position[0]; goal[1] = place->position[1]; goal[2] = release_z + c->approach_height_m; gripper = 0.0; break;
        case LOWER: goal[0] = place->position[0]; goal[1] = place->position[1]; goal[2] = release_z; gripper = 0.0; break;
        case RETREAT: goal[0] = place->position[0]; goal[1] = place->position[1]; goal[2] = release_z + c->approach_height_m; gripper = 1.0; break;
        case CLOSE:
        case OPEN:
            snprintf(row, sizeof row, "{\"type\":\"gripper\",\"action\":\"%s\"}", c->phase == CLOSE ? "close" : "open");
            c->phase++;
            goto answer;
        case FINISHED:
        default:
            *out = format_string("{\"commands\":[],\"done\":true,\"timings\":{\"planning_s\":%.9f,\"execution_s\":0}}",
                                 seconds_now() - started);
            return PVLA_STATUS_OK;
        }
        double d[3] = {goal[0] - tool[0], goal[1] - tool[1], goal[2] - tool[2]};
        double distance = sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]);
        double dyaw = yaw_error(g->yaw, yaw_now);
        if (distance <= POSITION_TOLERANCE_M && fabs(dyaw) <= YAW_TOLERANCE_RAD) {
            c->phase++;
            continue;
        }
        double scale = distance > c->max_step_m ? c->max_step_m / distance : 1.0;
        if (dyaw > MAX_YAW_STEP_RAD) dyaw = MAX_YAW_STEP_RAD;
        if (dyaw < -MAX_YAW_STEP_RAD) dyaw = -MAX_YAW_STEP_RAD;
        snprintf(row, sizeof row,
                 "{\"type\":\"end_effector_deltas\",\"rate_hz\":%.1f,\"actions\":[[%.9f,%.9f,%.9f,0,0,%.9f,%.1f]]}",
                 RATE_HZ, d[0] * scale, d[1] * scale, d[2] * scale, dyaw, gripper);
        break;
    }
answer:
    *out = format_string("{\"commands\":[%s],\"done\":false,\"timings\":{\"planning_s\":%.9f,\"execution_s\":0}}",
                         row, seconds_now() - started);
    return PVLA_STATUS_OK;
}

static void cpp_destroy(void *executor) { free(executor); }

static void cpp_free_string(char *s) { free(s); }

static const PvlaExecutorVtable VTABLE = {
    cpp_create, cpp_describe, cpp_reset, cpp_execute, cpp_destroy, cpp_free_string,
};

uint32_t pvla_executor_abi_version(void) { return PVLA_EXECUTOR_ABI_VERSION; }

const PvlaExecutorVtable *pvla_executor_vtable(void) { return &VTABLE; }

