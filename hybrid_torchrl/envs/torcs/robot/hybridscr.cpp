// hybridscr: a TORCS 1.3.7 robot module that hands its car to a client over UDP.
//
// Index 0 is the bridge car. It speaks either the SCR text protocol (as the SCR championship
// server does, so gym_torcs / snakeoil clients can drive it) or hybrid_torchrl's binary
// lock-step protocol (see protocol.h). Indices 1..9 are parked obstacle cars: they hold the
// brake wherever the starting grid put them.
//
// Everything is configured through environment variables set by whoever starts TORCS:
//   HYBRID_TORCS_MODE     "binary" (default) or "scr"
//   HYBRID_TORCS_HOST     address to bind (scr) / of the client (binary); default 127.0.0.1
//   HYBRID_TORCS_PORT     scr: port to listen on (default 3001); binary: the client's port
//   HYBRID_TORCS_TIMEOUT  seconds to wait for a client answer (binary: then quit TORCS, 0 =
//                         wait while the client's process lives; scr: then keep the last
//                         action, as the SCR server does)
//   HYBRID_TORCS_ANGLES   binary mode: 19 comma-separated rangefinder angles in degrees
//   HYBRID_TORCS_SELFTEST N: compare the rangefinders with a march along each ray at N places
//                         of the track, print the result and leave (tests use it)
//   HYBRID_TORCS_PARENT   pid of the process that started TORCS: when it is gone (its
//                         children are handed to another parent), TORCS leaves at once
//
// An episode is one race. A restart request ends the race (the race engine then starts the
// next race of the race file in the same process, reloading this module), so a reset costs a
// few milliseconds instead of a TORCS start.
#include <arpa/inet.h>
#include <dlfcn.h>
#include <errno.h>
#include <math.h>
#include <netinet/in.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/time.h>
#include <unistd.h>

#include <car.h>
#include <raceman.h>
#include <robot.h>
#include <robottools.h>
#include <tgf.h>
#include <track.h>

#include <string>

#include "protocol.h"
#include "sensors.h"

using namespace scr;

namespace {

const int kNumIndices = MAX_MOD_ITF;  // TORCS gives a module 10 interfaces
const double kShift = 0.9;            // shift up at 90 % of the red line
const double kShiftMargin = 4.0;      // [m/s] hysteresis for shifting down
// gym_torcs's rangefinder angles (the paper's experiments were built on gym_torcs).
const double kDefaultAngles[kTrackSensors] = {-45, -19, -12, -7, -4,   -2.5, -1.7, -1, -0.5, 0,
                                              0.5, 1,   1.7, 2.5, 4,  7,    12,   19, 45};

enum Mode { MODE_BINARY, MODE_SCR };

double now_seconds() {
    struct timeval tv;
    gettimeofday(&tv, NULL);
    return tv.tv_sec + 1e-6 * tv.tv_usec;
}

const char *env_or(const char *name, const char *fallback) {
    const char *v = getenv(name);
    return (v != NULL && v[0] != '\0') ? v : fallback;
}

// The bridge car's state for one race.
struct Bridge {
    Mode mode = MODE_BINARY;
    std::string host = "127.0.0.1";
    int port = 3001;
    double timeout = 30.0;
    long parent = 0;  // 0: nobody to watch
    double angles_deg[kTrackSensors];
    int fd = -1;
    sockaddr_in peer;
    bool have_peer = false;
    bool identified = false;  // SCR: a client sent its init message in this race

    tTrack *track = NULL;
    TrackSensors sensors;
    uint32_t episode = 0;
    uint32_t tick = 0;
    double dist_raced = 0.0;
    double prev_from_start = 0.0;
    bool have_prev = false;
    bool ending = false;  // this race is over for us: hold the car until the next one
    Action action;
    ObsPacket packet;
};

Bridge *bridge = NULL;

void fail(const char *what) {
    fprintf(stderr, "hybridscr: %s: %s\n", what, strerror(errno));
    fflush(stderr);
    exit(4);
}

void load_config(Bridge *b) {
    b->mode = strcmp(env_or("HYBRID_TORCS_MODE", "binary"), "scr") == 0 ? MODE_SCR : MODE_BINARY;
    b->host = env_or("HYBRID_TORCS_HOST", "127.0.0.1");
    b->port = atoi(env_or("HYBRID_TORCS_PORT", "3001"));
    b->timeout = atof(env_or("HYBRID_TORCS_TIMEOUT", b->mode == MODE_SCR ? "10" : "0"));
    b->parent = atol(env_or("HYBRID_TORCS_PARENT", "0"));
    for (int i = 0; i < kTrackSensors; ++i) b->angles_deg[i] = kDefaultAngles[i];
    const char *angles = getenv("HYBRID_TORCS_ANGLES");
    if (angles != NULL) {
        const char *p = angles;
        for (int i = 0; i < kTrackSensors && *p; ++i) {
            char *end = NULL;
            double v = strtod(p, &end);
            if (end == p) break;
            b->angles_deg[i] = v;
            p = (*end == ',') ? end + 1 : end;
        }
    }
    // Survives the module being unloaded between races: the next race gets the next number.
    b->episode = (uint32_t)atol(env_or("HYBRID_TORCS_EPISODE", "0")) + 1;
    char buf[32];
    snprintf(buf, sizeof(buf), "%u", b->episode);
    setenv("HYBRID_TORCS_EPISODE", buf, 1);
}

void open_socket(Bridge *b) {
    b->fd = socket(AF_INET, SOCK_DGRAM, 0);
    if (b->fd < 0) fail("socket");
    int one = 1;
    setsockopt(b->fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof(one));
    sockaddr_in addr;
    memset(&addr, 0, sizeof(addr));
    addr.sin_family = AF_INET;
    if (inet_pton(AF_INET, b->host.c_str(), &addr.sin_addr) != 1) {
        fprintf(stderr, "hybridscr: HYBRID_TORCS_HOST=%s is not an IPv4 address\n", b->host.c_str());
        exit(4);
    }
    if (b->mode == MODE_SCR) {
        addr.sin_port = htons((uint16_t)b->port);
        if (bind(b->fd, (sockaddr *)&addr, sizeof(addr)) < 0) fail("bind SCR port");
        fprintf(stderr, "hybridscr: SCR server waiting on %s:%d\n", b->host.c_str(), b->port);
    } else {
        addr.sin_port = 0;  // any free port: the client learns it from our first packet
        if (bind(b->fd, (sockaddr *)&addr, sizeof(addr)) < 0) fail("bind");
        memset(&b->peer, 0, sizeof(b->peer));
        b->peer.sin_family = AF_INET;
        b->peer.sin_addr = addr.sin_addr;
        b->peer.sin_port = htons((uint16_t)b->port);
        b->have_peer = true;
    }
    fflush(stderr);
}

void send_to_peer(Bridge *b, const void *data, size_t size) {
    if (!b->have_peer) return;
    sendto(b->fd, data, size, 0, (sockaddr *)&b->peer, sizeof(b->peer));
}

void send_text(Bridge *b, const char *text) { send_to_peer(b, text, strlen(text) + 1); }

// A TORCS whose client process died would otherwise wait out its timeout for nothing.
void check_parent(const Bridge *b) {
    if (b->parent != 0 && getppid() != (pid_t)b->parent) {
        fprintf(stderr, "hybridscr: the process that started TORCS (pid %ld) is gone, leaving\n",
                b->parent);
        exit(3);
    }
}

// Waits up to `seconds` (at most 1 s) for a datagram; returns its size, 0 on timeout.
ssize_t receive(Bridge *b, char *buf, size_t size, double seconds, sockaddr_in *from) {
    pollfd pfd = {b->fd, POLLIN, 0};
    if (seconds > 1.0) seconds = 1.0;
    int ms = seconds < 0 ? 0 : (int)(seconds * 1000.0);
    int ready = poll(&pfd, 1, ms);
    if (ready <= 0) {
        check_parent(b);
        return 0;
    }
    socklen_t len = sizeof(*from);
    ssize_t n = recvfrom(b->fd, buf, size - 1, 0, (sockaddr *)from, &len);
    if (n < 0) return 0;
    buf[n] = '\0';
    return n;
}

// Drops whatever a client sent before this race began (e.g. its restart request).
void drain(Bridge *b) {
    char buf[2048];
    while (recv(b->fd, buf, sizeof(buf), MSG_DONTWAIT) > 0) {
    }
}

int auto_gear(const tCarElt *car) {
    if (car->_gear <= 0) return 1;
    int top = car->_gearNb - 1 - car->_gearOffset;
    double wr = car->_wheelRadius(2);
    double up_ratio = car->_gearRatio[car->_gear + car->_gearOffset];
    if (car->_gear < top && car->_enginerpmRedLine / up_ratio * wr * kShift < car->_speed_x) {
        return car->_gear + 1;
    }
    if (car->_gear > 1) {
        double down_ratio = car->_gearRatio[car->_gear + car->_gearOffset - 1];
        if (car->_enginerpmRedLine / down_ratio * wr * kShift > car->_speed_x + kShiftMargin) {
            return car->_gear - 1;
        }
    }
    return car->_gear;
}

void hold(tCarElt *car) {
    car->_steerCmd = 0.0f;
    car->_accelCmd = 0.0f;
    car->_brakeCmd = 1.0f;
    car->_clutchCmd = 0.0f;
    car->_gearCmd = 0;
}

double clamp(double v, double lo, double hi) {
    if (!(v == v)) return 0.0;  // NaN
    return v < lo ? lo : (v > hi ? hi : v);
}

void apply(const Action &a, tCarElt *car) {
    car->_steerCmd = (tdble)clamp(a.steer, -1.0, 1.0);
    car->_accelCmd = (tdble)clamp(a.accel, 0.0, 1.0);
    car->_brakeCmd = (tdble)clamp(a.brake, 0.0, 1.0);
    car->_clutchCmd = (tdble)clamp(a.clutch, 0.0, 1.0);
    car->_gearCmd = a.gear == kGearAuto ? auto_gear(car) : (int)clamp(a.gear, -1, 6);
}

// Ends this race now; the race engine moves on to the next race of the race file.
void end_race(Bridge *b, tSituation *s) {
    b->ending = true;
    s->_raceState = RM_RACE_ENDED;
    // The console loop simulates 2 s before it looks at the race state; move its clock on so
    // the next race starts at once. Only in console mode: the 3D view runs on the wall clock.
    tRmInfo **re_info = (tRmInfo **)dlsym(RTLD_DEFAULT, "ReInfo");
    if (re_info != NULL && *re_info != NULL && (*re_info)->_displayMode == RM_DISP_MODE_CONSOLE) {
        (*re_info)->_reCurTime += 10.0;
    }
}

void fill_observation(Bridge *b, tCarElt *car, tSituation *s, Observation *obs) {
    double *v = obs->values;
    memset(v, 0, sizeof(obs->values));
    tTrkLocPos *pos = &car->_trkPos;
    double width = pos->seg->width;
    double angle = RtTrackSideTgAngleL(pos) - car->_yaw;
    v[F_ANGLE] = atan2(sin(angle), cos(angle));
    v[F_CUR_LAP_TIME] = car->_curLapTime;
    v[F_DAMAGE] = car->_dammage;
    v[F_DIST_FROM_START] = car->_distFromStartLine;
    v[F_DIST_RACED] = b->dist_raced;
    v[F_FUEL] = car->_fuel;
    v[F_GEAR] = car->_gear;
    v[F_LAST_LAP_TIME] = car->_lastLapTime;
    opponent_sensors(car, s, v + F_OPPONENTS);
    v[F_RACE_POS] = car->_pos;
    v[F_RPM] = car->_enginerpm * 10.0;  // SCR's unit (rad/s * 10), kept for SCR clients
    v[F_SPEED_X] = car->_speed_x * 3.6;
    v[F_SPEED_Y] = car->_speed_y * 3.6;
    v[F_SPEED_Z] = car->_speed_z * 3.6;
    double track_pos = width > 0 ? pos->toMiddle / (0.5 * width) : 0.0;
    v[F_TRACK_POS] = track_pos;
    double headings[kTrackSensors + kFocusSensors];
    double ranges[kTrackSensors + kFocusSensors];
    int n = kTrackSensors;
    for (int i = 0; i < kTrackSensors; ++i) headings[i] = car->_yaw - b->angles_deg[i] * M_PI / 180.0;
    bool focus_on = fabs(b->action.focus) <= 90.0;
    if (focus_on) {
        for (int i = 0; i < kFocusSensors; ++i) {
            headings[n++] = car->_yaw - (b->action.focus + i - 2) * M_PI / 180.0;
        }
    }
    bool on_track = fabs(track_pos) <= 1.0;
    if (on_track) b->sensors.cast(car->_pos_X, car->_pos_Y, car->_distFromStartLine, headings, n, ranges);
    for (int i = 0; i < kTrackSensors; ++i) v[F_TRACK + i] = on_track ? ranges[i] : -1.0;
    for (int i = 0; i < kFocusSensors; ++i) {
        v[F_FOCUS + i] = (on_track && focus_on) ? ranges[kTrackSensors + i] : -1.0;
    }
    for (int i = 0; i < 4; ++i) v[F_WHEEL_SPIN_VEL + i] = car->_wheelSpinVel(i);
    v[F_Z] = car->_pos_Z - RtTrackHeightL(pos);
    v[F_TIME] = s->currentTime;
    v[F_LAPS] = car->_laps > 1 ? car->_laps - 1 : 0;
    v[F_POS_X] = car->_pos_X;
    v[F_POS_Y] = car->_pos_Y;
    v[F_YAW] = car->_yaw;
    v[F_TRACK_LENGTH] = b->sensors.track_length();
    v[F_SEG_WIDTH] = width;
    v[F_CAR_STATE] = car->_state;
    v[F_STEER_APPLIED] = car->_steerCmd;
    v[F_ACCEL_APPLIED] = car->_accelCmd;
    v[F_BRAKE_APPLIED] = car->_brakeCmd;
}

// SCR's distance raced: the sum of the changes of the distance from the start line.
void update_distance(Bridge *b, const tCarElt *car) {
    double d = car->_distFromStartLine;
    if (b->have_prev) {
        double step = d - b->prev_from_start;
        double length = b->sensors.track_length();
        if (step > 0.5 * length) step -= length;
        if (step < -0.5 * length) step += length;
        b->dist_raced += step;
    }
    b->prev_from_start = d;
    b->have_prev = true;
}

// Binary lock-step exchange for one tick. Returns the command the client sent.
uint32_t exchange_binary(Bridge *b, const Observation &obs, uint32_t flags) {
    ObsPacket &pkt = b->packet;
    pkt.magic = kObsMagic;
    pkt.version = kProtocolVersion;
    pkt.episode = b->episode;
    pkt.tick = b->tick;
    pkt.flags = flags;
    pkt.pad = 0;
    memcpy(pkt.values, obs.values, sizeof(pkt.values));
    send_to_peer(b, &pkt, sizeof(pkt));
    if (flags & kFlagCarOut) return kCmdRestart;  // nothing more to drive
    // Timeout 0: wait as long as the client's process lives (it may be busy learning).
    bool forever = b->timeout <= 0;
    double deadline = now_seconds() + b->timeout;
    char buf[2048];
    for (;;) {
        double left = forever ? 1.0 : deadline - now_seconds();
        if (left <= 0) {
            fprintf(stderr, "hybridscr: no answer from the client for %.1f s, leaving TORCS\n",
                    b->timeout);
            exit(3);
        }
        sockaddr_in from;
        ssize_t n = receive(b, buf, sizeof(buf), left, &from);
        if (n != (ssize_t)sizeof(ActPacket)) continue;
        ActPacket act;
        memcpy(&act, buf, sizeof(act));
        if (act.magic != kActMagic) continue;
        if (act.cmd == kCmdQuit) exit(0);
        if (act.cmd == kCmdResend) {
            send_to_peer(b, &pkt, sizeof(pkt));
            continue;
        }
        // A restart for an earlier race (a late duplicate) must not end this one.
        if (act.cmd == kCmdRestart) {
            if (act.episode == b->episode) return kCmdRestart;
            continue;
        }
        if (act.episode != b->episode || act.tick != b->tick) continue;  // stale
        b->action.steer = act.steer;
        b->action.accel = act.accel;
        b->action.brake = act.brake;
        b->action.clutch = act.clutch;
        b->action.focus = act.focus;
        b->action.gear = act.gear;
        return kCmdDrive;
    }
}

// Blocks until an SCR client identifies itself.
void wait_for_scr_client(Bridge *b) {
    char buf[2048];
    double angles[kTrackSensors];
    for (;;) {
        sockaddr_in from;
        ssize_t n = receive(b, buf, sizeof(buf), 1.0, &from);
        if (n <= 0) continue;
        int got = parse_scr_init(buf, angles);
        if (got < 0) continue;
        for (int i = 0; i < got; ++i) b->angles_deg[i] = angles[i];
        b->peer = from;
        b->have_peer = true;
        b->identified = true;
        send_text(b, "***identified***");
        fprintf(stderr, "hybridscr: SCR client %s:%d identified\n", inet_ntoa(from.sin_addr),
                ntohs(from.sin_port));
        fflush(stderr);
        return;
    }
}

// SCR exchange for one tick. Returns the command the client sent.
uint32_t exchange_scr(Bridge *b, const Observation &obs, uint32_t flags) {
    std::string text = format_scr(obs);
    send_text(b, text.c_str());
    if (flags & kFlagCarOut) {
        send_text(b, "***shutdown***");
        return kCmdRestart;
    }
    double deadline = now_seconds() + b->timeout;
    char buf[2048];
    for (;;) {
        double left = deadline - now_seconds();
        if (left <= 0) {
            fprintf(stderr, "hybridscr: SCR client silent for %.1f s, keeping its last action\n",
                    b->timeout);
            fflush(stderr);
            return kCmdDrive;
        }
        sockaddr_in from;
        ssize_t n = receive(b, buf, sizeof(buf), left, &from);
        if (n <= 0) continue;
        double angles[kTrackSensors];
        int got = parse_scr_init(buf, angles);
        if (got >= 0) {  // a client (re)connecting in the middle of a race
            for (int i = 0; i < got; ++i) b->angles_deg[i] = angles[i];
            b->peer = from;
            send_text(b, "***identified***");
            send_text(b, text.c_str());
            continue;
        }
        Action action = b->action;
        action.meta = 0;
        if (!parse_scr_action(buf, &action)) continue;
        b->action = action;
        if (action.meta == 1) {
            send_text(b, "***restart***");
            return kCmdRestart;
        }
        return kCmdDrive;
    }
}

void drive_bridge(tCarElt *car, tSituation *s) {
    Bridge *b = bridge;
    bool running = (s->_raceState & (RM_RACE_RUNNING | RM_RACE_FINISHING)) != 0;
    if (b == NULL || !running || b->ending) {
        hold(car);
        return;
    }
    if (b->tick == 0 && b->mode == MODE_BINARY) drain(b);
    // The client's rangefinder angles come with its identification: wait for it first.
    if (b->mode == MODE_SCR && !b->identified) wait_for_scr_client(b);
    update_distance(b, car);
    Observation obs;
    fill_observation(b, car, s, &obs);
    uint32_t flags = b->tick == 0 ? kFlagFirst : 0;
    const int out_states = RM_CAR_STATE_ELIMINATED | RM_CAR_STATE_BROKEN | RM_CAR_STATE_OUTOFGAS |
                           RM_CAR_STATE_DNF;
    if (car->_state & out_states) flags |= kFlagCarOut;
    if (car->_state & RM_CAR_STATE_FINISH) flags |= kFlagRaceOver | kFlagCarOut;
    uint32_t cmd = b->mode == MODE_SCR ? exchange_scr(b, obs, flags) : exchange_binary(b, obs, flags);
    b->tick++;
    if (cmd == kCmdRestart) {
        end_race(b, s);
        hold(car);
        return;
    }
    apply(b->action, car);
}

// ---- TORCS robot interface ----

void init_track(int index, tTrack *track, void *car_handle, void **car_parm_handle, tSituation *s) {
    (void)car_handle;
    (void)s;
    *car_parm_handle = NULL;  // the car's default setup
    if (index == 0 && bridge != NULL) bridge->track = track;
}

void new_race(int index, tCarElt *car, tSituation *s) {
    (void)car;
    (void)s;
    if (index != 0 || bridge == NULL) return;
    Bridge *b = bridge;
    b->sensors.init(b->track);
    const char *samples = getenv("HYBRID_TORCS_SELFTEST");
    if (samples != NULL && atoi(samples) > 0) {
        int rays;
        double max_error, mean_error;
        self_test(b->track, b->sensors, atoi(samples), &rays, &max_error, &mean_error);
        printf("hybridscr selftest: track %s length %.1f rays %d max_error %.4f mean_error %.4f\n",
               b->track->internalname, b->track->length, rays, max_error, mean_error);
        fflush(stdout);
        exit(0);
    }
    b->tick = 0;
    b->dist_raced = 0.0;
    b->have_prev = false;
    b->ending = false;
    b->identified = false;
    b->action = Action();
    if (b->mode == MODE_BINARY) b->action.gear = kGearAuto;
    if (b->fd < 0) open_socket(b);
}

void drive(int index, tCarElt *car, tSituation *s) {
    if (index == 0) {
        drive_bridge(car, s);
    } else {
        hold(car);
    }
}

int pit_cmd(int index, tCarElt *car, tSituation *s) {
    (void)index;
    (void)car;
    (void)s;
    return ROB_PIT_IM;
}

void end_race_cb(int index, tCarElt *car, tSituation *s) {
    (void)car;
    (void)s;
    if (index == 0 && bridge != NULL && bridge->mode == MODE_SCR && bridge->identified &&
        !bridge->ending) {
        send_text(bridge, "***shutdown***");
    }
}

void shutdown_cb(int index) {
    if (index != 0 || bridge == NULL) return;
    if (bridge->fd >= 0) close(bridge->fd);
    delete bridge;
    bridge = NULL;
}

int init_funct(int index, void *pt) {
    tRobotItf *itf = (tRobotItf *)pt;
    itf->rbNewTrack = init_track;
    itf->rbNewRace = new_race;
    itf->rbDrive = drive;
    itf->rbPitCmd = pit_cmd;
    itf->rbEndRace = end_race_cb;
    itf->rbShutdown = shutdown_cb;
    itf->index = index;
    if (index == 0) {
        if (bridge == NULL) bridge = new Bridge();
        load_config(bridge);
        check_parent(bridge);
    }
    return 0;
}

const char *kNames[kNumIndices] = {"hybridscr",          "hybridscr parked 1", "hybridscr parked 2",
                                   "hybridscr parked 3", "hybridscr parked 4", "hybridscr parked 5",
                                   "hybridscr parked 6", "hybridscr parked 7", "hybridscr parked 8",
                                   "hybridscr parked 9"};

}  // namespace

extern "C" int hybridscr(tModInfo *mod_info) {
    memset(mod_info, 0, kNumIndices * sizeof(tModInfo));
    for (int i = 0; i < kNumIndices; ++i) {
        mod_info[i].name = strdup(kNames[i]);
        mod_info[i].desc = strdup(i == 0 ? "car driven by a UDP client (SCR or binary protocol)"
                                         : "parked obstacle car");
        mod_info[i].fctInit = init_funct;
        mod_info[i].gfId = ROB_IDENT;
        mod_info[i].index = i;
    }
    return 0;
}
