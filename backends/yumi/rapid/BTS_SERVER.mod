MODULE BTS_SERVER
    !***********************************************************************
    ! bt_search socket server for one ABB YuMi (IRB 14000) arm task.
    !
    ! Load this module into T_ROB_L and into T_ROB_R (one copy per task) and
    ! set BTS_PORT in each: 5000 in T_ROB_L, 5001 in T_ROB_R (the cell file's
    ! --robot port plus the arm's port_offset). The client is
    ! backends/yumi/client.py; the protocol is backends/yumi/protocol.py:
    !   request  "CODE ARG ... #"       reply  "CODE STATUS PAYLOAD #"
    !   STATUS 1 done, 0 refused (payload says why), 2 collision stop
    ! Positions in mm in wobj0 (the robot's base frame), orientations as RAPID
    ! quaternions, speeds mm/s and deg/s. One client, one request at a time;
    ! a move is answered when the arm stands at its target (fine point).
    !
    ! Needs: RobotWare option PC Interface (sockets), the SmartGripper
    ! add-in (g_MoveTo, g_GripIn, g_GetPos, g_VacuumOn1, g_VacuumOff1,
    ! g_GetPressure1) with the gripper calibrated, and Collision Detection.
    ! Not run on a controller by the bt_search project: see docs/yumi.md.
    !***********************************************************************

    CONST num BTS_PORT := 5000;            ! 5001 in T_ROB_R
    CONST string BTS_VERSION := "BTS1";
    CONST num BTS_MAX_TCP := 250;          ! mm/s: the controller's own cap
    CONST num BTS_MAX_ORI := 180;          ! deg/s
    CONST num BTS_HOLD_WIDTH := 1.0;       ! mm: jaws closed wider than this hold something
    CONST num BTS_HOLD_PRESSURE := -20;    ! kPa: the vacuum sealed below this

    ! The TCP: jaws, the grasp centre between the pads; suction, the cup's lip.
    ! Set the frame and the load to the tool this arm holds.
    PERS tooldata bts_tool := [TRUE,[[0,0,136],[1,0,0,0]],[0.262,[7.8,11.9,50.7],[1,0,0,0],0.00022,0.00024,0.00009]];

    VAR socketdev bts_server;
    VAR socketdev bts_client;
    VAR string bts_buf;
    VAR num bts_code;
    VAR num bts_arg{10};
    VAR num bts_nargs;
    VAR bool bts_stopped := FALSE;
    VAR bool bts_ok;

    PROC main()
        bts_listen;
        WHILE TRUE DO
            bts_read;
            bts_dispatch;
        ENDWHILE
    ERROR
        IF ERRNO = ERR_SOCK_CLOSED OR ERRNO = ERR_SOCK_TIMEOUT THEN
            ! the client went away (noticed at the next read or reply: a move under way
            ! has completed): clear the path and wait for the next client
            StopMove;
            ClearPath;
            StartMove;
            SocketClose bts_client;
            SocketAccept bts_server, bts_client \Time:=WAIT_MAX;
            bts_buf := "";
            RETRY;
        ENDIF
    ENDPROC

    PROC bts_listen()
        SocketClose bts_server;
        SocketClose bts_client;
        SocketCreate bts_server;
        SocketBind bts_server, GetSysInfo(\LanIp), BTS_PORT;
        SocketListen bts_server;
        SocketAccept bts_server, bts_client \Time:=WAIT_MAX;
        bts_buf := "";
    ENDPROC

    ! Read until a '#' ends a request (a RAPID string holds 80 characters: every
    ! request of the protocol is shorter), then split it into code and numbers.
    PROC bts_read()
        VAR string chunk;
        VAR num hash;
        VAR num pos;
        VAR num next;
        VAR string word;
        hash := StrFind(bts_buf, 1, "#");
        WHILE hash > StrLen(bts_buf) DO
            SocketReceive bts_client \Str:=chunk \Time:=WAIT_MAX;
            IF StrLen(bts_buf) + StrLen(chunk) > 80 THEN
                bts_buf := "";
                bts_reply 99, 0, "parse error: message too long";
            ELSE
                bts_buf := bts_buf + chunk;
            ENDIF
            hash := StrFind(bts_buf, 1, "#");
        ENDWHILE
        word := StrPart(bts_buf, 1, hash - 1);
        IF hash < StrLen(bts_buf) THEN
            bts_buf := StrPart(bts_buf, hash + 1, StrLen(bts_buf) - hash);
        ELSE
            bts_buf := "";
        ENDIF
        ! word now holds "CODE ARG ARG ..."
        bts_nargs := -1;
        bts_ok := TRUE;
        pos := 1;
        WHILE pos <= StrLen(word) AND bts_ok DO
            pos := StrFind(word, pos, STR_WHITE \NotInSet);
            IF pos <= StrLen(word) THEN
                next := StrFind(word, pos, STR_WHITE);
                IF bts_nargs = -1 THEN
                    bts_ok := StrToVal(StrPart(word, pos, next - pos), bts_code);
                ELSEIF bts_nargs < 10 THEN
                    bts_ok := StrToVal(StrPart(word, pos, next - pos), bts_arg{bts_nargs + 1});
                ELSE
                    bts_ok := FALSE;
                ENDIF
                bts_nargs := bts_nargs + 1;
                pos := next;
            ENDIF
        ENDWHILE
    ENDPROC

    PROC bts_reply(num code, num status, string payload)
        IF payload = "" THEN
            SocketSend bts_client \Str:=NumToStr(code, 0) + " " + NumToStr(status, 0) + " #";
        ELSE
            SocketSend bts_client \Str:=NumToStr(code, 0) + " " + NumToStr(status, 0) + " " + payload + " #";
        ENDIF
    ENDPROC

    FUNC bool bts_count(num n)
        IF NOT bts_ok OR bts_nargs <> n THEN
            bts_reply bts_code, 0, "parse error: expected " + NumToStr(n, 0) + " values";
            RETURN FALSE;
        ENDIF
        RETURN TRUE;
    ENDFUNC

    FUNC bool bts_may_move()
        IF bts_stopped THEN
            bts_reply bts_code, 0, "not allowed: the controller is stopped";
            RETURN FALSE;
        ENDIF
        RETURN TRUE;
    ENDFUNC

    PROC bts_dispatch()
        VAR robtarget here;
        IF NOT bts_ok OR bts_nargs < 0 THEN
            bts_reply 99, 0, "parse error: not CODE ARG ... #";
            RETURN;
        ENDIF
        TEST bts_code
        CASE 0:
            ! Ping
            IF bts_count(0) bts_reply 0, 1, BTS_VERSION + " " + GetTaskName();
        CASE 1:
            ! GetPose
            IF bts_count(0) THEN
                here := CRobT(\Tool:=bts_tool \WObj:=wobj0);
                bts_reply 1, 1, NumToStr(here.trans.x, 2) + " " + NumToStr(here.trans.y, 2) + " " + NumToStr(here.trans.z, 2) + " " + NumToStr(here.rot.q1, 6) + " " + NumToStr(here.rot.q2, 6) + " " + NumToStr(here.rot.q3, 6) + " " + NumToStr(here.rot.q4, 6);
            ENDIF
        CASE 2:
            IF bts_count(9) AND bts_may_move() bts_movel;
        CASE 3:
            ! GripperMove width mm
            IF bts_count(1) AND bts_may_move() THEN
                g_MoveTo bts_arg{1};
                bts_reply 3, 1, "";
            ENDIF
        CASE 4:
            ! Grip force N: close on an object
            IF bts_count(1) AND bts_may_move() THEN
                g_GripIn \holdForce:=bts_arg{1};
                bts_reply 4, 1, NumToStr(g_GetPos(), 1);
            ENDIF
        CASE 5:
            ! Vacuum 1|0
            IF bts_count(1) AND bts_may_move() THEN
                IF bts_arg{1} >= 0.5 THEN
                    g_VacuumOn1;
                ELSE
                    g_VacuumOff1;
                ENDIF
                bts_reply 5, 1, "";
            ENDIF
        CASE 6:
            ! ReadHold: held (1/0) and the jaws' width
            IF bts_count(0) bts_reply 6, 1, bts_held() + " " + NumToStr(g_GetPos(), 1);
        CASE 7:
            IF bts_count(0) THEN
                bts_stopped := TRUE;
                bts_reply 7, 1, "";
            ENDIF
        CASE 8:
            IF bts_count(0) THEN
                bts_stopped := FALSE;
                bts_reply 8, 1, "";
            ENDIF
        CASE 9:
            IF bts_count(0) THEN
                IF bts_stopped THEN
                    bts_reply 9, 1, "stopped";
                ELSE
                    bts_reply 9, 1, "running";
                ENDIF
            ENDIF
        CASE 10:
            IF bts_count(1) AND bts_may_move() THEN
                WaitTime bts_arg{1};
                bts_reply 10, 1, "";
            ENDIF
        DEFAULT:
            bts_reply bts_code, 0, "parse error: unknown request code";
        ENDTEST
    ENDPROC

    FUNC string bts_held()
        IF g_GetPos() > BTS_HOLD_WIDTH OR g_GetPressure1() < BTS_HOLD_PRESSURE THEN
            RETURN "1";
        ENDIF
        RETURN "0";
    ENDFUNC

    ! MoveL x y z q1 q2 q3 q4 v_tcp v_ori: refused if unreachable or too fast;
    ! a collision stop is answered with status 2 where the arm stopped.
    PROC bts_movel()
        VAR robtarget target;
        VAR jointtarget joints;
        VAR speeddata speed;
        VAR num err := 0;
        IF bts_arg{8} <= 0 OR bts_arg{8} > BTS_MAX_TCP OR bts_arg{9} <= 0 OR bts_arg{9} > BTS_MAX_ORI THEN
            bts_reply 2, 0, "speed out of range";
            RETURN;
        ENDIF
        target := CRobT(\Tool:=bts_tool \WObj:=wobj0);   ! keeps the arm angle and configuration
        target.trans := [bts_arg{1}, bts_arg{2}, bts_arg{3}];
        target.rot := NOrient([bts_arg{4}, bts_arg{5}, bts_arg{6}, bts_arg{7}]);
        joints := CalcJointT(target, bts_tool \WObj:=wobj0 \ErrorNumber:=err);
        IF err = ERR_ROBLIMIT OR err = ERR_OUTSIDE_REACH THEN
            bts_reply 2, 0, "unreachable";
            RETURN;
        ENDIF
        speed := [bts_arg{8}, bts_arg{9}, 5000, 1000];
        ConfL \Off;
        MoveL target, speed, fine, bts_tool \WObj:=wobj0;
        bts_reply 2, 1, "";
    ERROR
        IF ERRNO = ERR_COLL_STOP THEN
            ! motion supervision stopped the arm: it stays where it stopped
            StopMove;
            ClearPath;
            StartMove;
            bts_reply 2, 2, "motion supervision: collision";
            RETURN;
        ENDIF
    ENDPROC
ENDMODULE
