// SCR text formatting and parsing.
#include "protocol.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

namespace scr {

namespace {

void append_field(std::string *out, const char *name, const double *values, int n) {
    char buf[64];
    out->push_back('(');
    out->append(name);
    for (int i = 0; i < n; ++i) {
        snprintf(buf, sizeof(buf), " %.6g", values[i]);
        out->append(buf);
    }
    out->push_back(')');
}

// Finds "(name " in text and reads the number after it.
bool read_number(const char *text, const char *name, double *value) {
    char key[32];
    snprintf(key, sizeof(key), "(%s ", name);
    const char *p = strstr(text, key);
    if (p == NULL) return false;
    char *end = NULL;
    double v = strtod(p + strlen(key), &end);
    if (end == p + strlen(key)) return false;
    *value = v;
    return true;
}

}  // namespace

std::string format_scr(const Observation &obs) {
    const double *v = obs.values;
    std::string out;
    out.reserve(1024);
    append_field(&out, "angle", v + F_ANGLE, 1);
    append_field(&out, "curLapTime", v + F_CUR_LAP_TIME, 1);
    append_field(&out, "damage", v + F_DAMAGE, 1);
    append_field(&out, "distFromStart", v + F_DIST_FROM_START, 1);
    append_field(&out, "distRaced", v + F_DIST_RACED, 1);
    append_field(&out, "focus", v + F_FOCUS, kFocusSensors);
    append_field(&out, "fuel", v + F_FUEL, 1);
    append_field(&out, "gear", v + F_GEAR, 1);
    append_field(&out, "lastLapTime", v + F_LAST_LAP_TIME, 1);
    append_field(&out, "opponents", v + F_OPPONENTS, kOpponentSensors);
    append_field(&out, "racePos", v + F_RACE_POS, 1);
    append_field(&out, "rpm", v + F_RPM, 1);
    append_field(&out, "speedX", v + F_SPEED_X, 1);
    append_field(&out, "speedY", v + F_SPEED_Y, 1);
    append_field(&out, "speedZ", v + F_SPEED_Z, 1);
    append_field(&out, "track", v + F_TRACK, kTrackSensors);
    append_field(&out, "trackPos", v + F_TRACK_POS, 1);
    append_field(&out, "wheelSpinVel", v + F_WHEEL_SPIN_VEL, 4);
    append_field(&out, "z", v + F_Z, 1);
    return out;
}

bool parse_scr_action(const char *text, Action *action) {
    bool any = false;
    double v;
    if (read_number(text, "accel", &v)) { action->accel = v; any = true; }
    if (read_number(text, "brake", &v)) { action->brake = v; any = true; }
    if (read_number(text, "gear", &v)) { action->gear = (int)v; any = true; }
    if (read_number(text, "steer", &v)) { action->steer = v; any = true; }
    if (read_number(text, "clutch", &v)) { action->clutch = v; any = true; }
    if (read_number(text, "focus", &v)) { action->focus = v; any = true; }
    if (read_number(text, "meta", &v)) { action->meta = (int)v; any = true; }
    return any;
}

int parse_scr_init(const char *text, double *angles_deg) {
    const char *p = strstr(text, "(init");
    if (p == NULL) return -1;
    p += strlen("(init");
    int n = 0;
    while (n < kTrackSensors) {
        char *end = NULL;
        double v = strtod(p, &end);
        if (end == p) break;
        angles_deg[n++] = v;
        p = end;
    }
    return n;
}

}  // namespace scr
